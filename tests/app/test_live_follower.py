"""The follower's queue (app.live.follower): bounded, never waiting, keeping only the latest state,
and giving up on a viewer that stays behind — checked on the queue itself, with a real event loop."""

from __future__ import annotations

import asyncio

from app.live import Follower


def run(coro: object) -> object:
    return asyncio.run(coro)  # type: ignore[arg-type]


def test_a_burst_of_states_keeps_only_the_latest_and_order_is_kept() -> None:
    async def go() -> list[str | bytes]:
        f = Follower(1)
        sent: list[str | bytes] = []
        for i in range(10):
            f.push(f"state {i}", kind="state")
        f.push("steps A", kind="steps")  # the state before it goes first, then the steps
        for i in range(10, 15):
            f.push(f"state {i}", kind="state")

        async def send(text: str | bytes) -> None:
            sent.append(text)
            if len(sent) == 3:
                f.close()

        await asyncio.wait_for(f.pump(send), 5)
        return sent

    assert run(go()) == ["state 9", "steps A", "state 14"]


def test_a_viewer_that_does_not_read_falls_behind_and_costs_nothing_more() -> None:
    async def go() -> None:
        f = Follower(1)
        drained: list[int] = []
        f.on_drained = lambda x: drained.append(x.fid)
        for i in range(Follower.MAX_MESSAGES):
            assert f.push(f"m{i}", kind="steps")
        assert not f.lagging
        assert not f.push("one too many", kind="steps")
        assert f.lagging and not f.queue and f.bytes == 0, "what it held is dropped"
        for _ in range(10_000):
            assert not f.push("x" * 1000, kind="steps")
        assert not f.queue and f.bytes == 0, "a viewer behind is queued nothing more (its snapshot carries it all)"
        # once its socket drains, it asks for the whole run, once
        task = asyncio.create_task(f.pump(lambda t: asyncio.sleep(0)))
        await asyncio.sleep(0.05)
        assert drained == [1]
        f.synced(gen=3)
        assert not f.lagging and f.synced_gen == 3
        f.close()
        await asyncio.wait_for(task, 5)

    run(go())


def test_a_viewer_behind_too_long_or_too_often_is_dropped_with_the_reason() -> None:
    f = Follower(1)
    assert f.overdue() is None
    f.fall_behind()
    assert f.overdue() is None
    assert f.behind_since is not None
    why = f.overdue(now=f.behind_since + Follower.DROP_S + 0.1)
    assert why is not None and "fell behind" in why and "reload" in why
    g = Follower(2)
    g.synced(gen=0)  # its first whole run
    for k in range(Follower.MAX_RESYNCS):
        g.fall_behind()
        g.synced(gen=k + 1)
    assert g.overdue() is not None and "times" in (g.overdue() or "")


def test_a_snapshot_is_queued_past_the_byte_limit() -> None:
    f = Follower(1)
    f.fall_behind()
    big = b"x" * (Follower.MAX_BYTES + 1)
    assert f.push(big, kind="steps", whole=True) and f.queue[-1] is big
