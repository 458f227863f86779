"""viser's WebSocket wire, as a test client speaks it (viser 1.1.1, the pinned release).

A server→client frame is two little-endian uint64 (the msgpack's size, then its compressed size),
the zstd-compressed msgpack of ``{"messages": [...]}``, then binary buffers; a client→server
message is one msgpack map whose ``type`` names the message class.
"""

from __future__ import annotations

from typing import Any

import msgspec.msgpack
import viser
import zstandard
from viser._messages import ViewerCameraMessage

SUBPROTOCOL = f"viser-v{viser.__version__}"
"""The subprotocol viser's client offers, and the relay requires."""


def gui_messages(frame: bytes) -> list[dict[str, Any]]:
    """The messages of one viser server→client frame."""
    size = int.from_bytes(frame[0:8], "little")
    compressed = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + compressed], max_output_size=size)
    messages: list[dict[str, Any]] = msgspec.msgpack.decode(inner)["messages"]
    return messages


def camera_message() -> bytes:
    """A viewer camera message, as the browser's client sends first: viser counts a client as
    connected (and runs its connect callbacks, the console's among them) only after it."""
    camera = ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.0, 0.0, 1.0),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=480,
        image_width=640,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    )
    return msgspec.msgpack.encode(camera.as_serializable_dict())
