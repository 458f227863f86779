"""Closed tabs' drafts (server.console.drafts.DraftBook): kept once, for a while, for a bounded number of tabs."""

from __future__ import annotations

from server.console.drafts import DraftBook


class Clock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def test_a_tabs_drafts_are_given_back_once() -> None:
    book = DraftBook()
    book.keep("a" * 32, {"0:target axis 0 [mm]": "40"})
    assert book.take("a" * 32) == {"0:target axis 0 [mm]": "40"}
    assert book.take("a" * 32) == {}
    assert book.take("b" * 32) == {}


def test_drafts_expire_and_nothing_typed_forgets_the_tab() -> None:
    clock = Clock()
    book = DraftBook(keep_s=10.0, clock=clock)
    book.keep("a", {"k": "1"})
    clock.now_s = 10.5
    assert book.take("a") == {}
    book.keep("b", {"k": "1"})
    book.keep("b", {})
    assert book.take("b") == {}


def test_only_the_newest_tabs_are_kept() -> None:
    book = DraftBook(max_tabs=2)
    for tab in ("a", "b", "c"):
        book.keep(tab, {"k": tab})
    assert book.take("a") == {}
    assert book.take("b") == {"k": "b"} and book.take("c") == {"k": "c"}
