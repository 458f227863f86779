"""The command pipe between the API process and the real loop process (reference config, sim HAL).

The loop polls the pipe only in periods that find the API's count of messages sent changed
(:attr:`StatusBlock.commands_sent`); after every ``PIPE_BACKSTOP_PERIODS``-th period's work it
polls in any case, and reads what that found at the next period's start.
These check both halves: counted commands are each answered in turn, and a message that was never
counted is still found and answered by the backstop poll.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from server.loop.client import LoopClient
from server.machine.commands import Answer, Enable, GetStatus, Request
from tests.paths import ROOT


@pytest.fixture(scope="module")
def client() -> Iterator[LoopClient]:
    c = LoopClient(ROOT / "configs" / "reference.yaml")
    try:
        yield c
    finally:
        c.stop()


def test_every_counted_command_is_answered_in_turn(client: LoopClient) -> None:
    before = client.status.commands_sent
    ticks = [int(client.call(GetStatus())["tick"]) for _ in range(30)]  # type: ignore[index]
    assert client.status.commands_sent == before + 30
    # Each answered at a cycle boundary of its own, in order.
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)
    client.call(Enable())
    assert client.call(GetStatus())["state"] == "enabled"  # type: ignore[index]


def test_an_uncounted_message_is_found_by_the_backstop_poll(client: LoopClient) -> None:
    before = client.status.commands_sent
    with client._lock:  # as call() does, but without counting the message
        client._commands.send(Request(10_000, GetStatus()))
        assert client._commands.poll(5.0), "no answer to an uncounted message"
        answer: Answer = client._commands.recv()
    assert answer.id == 10_000 and "state" in answer.outcome  # type: ignore[operator]
    assert client.status.commands_sent == before
    # The loop kept running, and counted commands are still answered.
    tick = int(client.status.tick)
    assert int(client.call(GetStatus())["tick"]) >= tick  # type: ignore[index]
