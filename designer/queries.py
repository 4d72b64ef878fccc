"""Design queries answered off the designer service's loop.

The service's loop reads health, heals links, answers weights queries (late joiners) and
watches SIGTERM. A design query solved in that loop stopped all of it for as long as the solve
took: P1 on 300 points runs for minutes, so one query (well-formed, 110 kB) left the swarm
without heals and the service deaf to SIGTERM until it was SIGKILLed. Here decoding stays in the
loop (a bad request is refused at once), solving runs in one worker thread (the solvers release
the GIL: the loop's turns stayed under 25 ms during a 2 s P1 solve), and at most ``limit``
queries wait or run: one more is refused at once as busy, so a flood costs a reply each.
Publishing a design (``publish``) changes the service's epoch, so it happens in the loop, when
the solved query is handed back (`DesignQueries.finished`). A SIGTERM during a solve does not
wait for it: the service closes its session and leaves without finalising Python
(`run_service`), since finalising under a thread inside the solver's native code crashed.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from typing import Any

from rigidswarm.designer.problem import DesignError
from rigidswarm.model.formations import FormationError
from rigidswarm.model.stress import StressDesign
from rigidswarm.wire.codec import WireError
from rigidswarm.wire.messages import DesignReply, DesignRequest

MAX_QUEUED_QUERIES = 4  # design queries waiting or being solved; one more is refused as busy


def refusal(req: DesignRequest, exc: Exception) -> DesignReply:
    """The reply to a request that could not be designed (or published): the reason."""
    known = isinstance(exc, (DesignError, FormationError, ValueError))
    return DesignReply(request_id=req.request_id, ok=False,
                       error=str(exc) if known else f"design failed: {type(exc).__name__}: {exc}")


def design_reply(req: DesignRequest, design: StressDesign,
                 adopt: Callable[[StressDesign], int]) -> DesignReply:
    """The reply to a solved ``req`` (never raises); with ``publish``, ``adopt`` makes the
    design the swarm's next epoch and returns its number (or raises DesignError)."""
    try:
        epoch = adopt(design) if req.publish else None
    except Exception as exc:
        return refusal(req, exc)
    return DesignReply(request_id=req.request_id, ok=True, design=design.to_dict(), epoch=epoch)


class DesignQueries:
    """Design queries solved by ``solve`` in one worker thread (see the module docstring).

    ``submit`` takes a query and its payload and returns the reply to send at once (a bad
    request, or busy), or None when the query was queued; ``finished`` yields each solved
    ``(query, request, design or refusal)``, for `design_reply` in the loop."""

    def __init__(self, solve: Callable[[DesignRequest], StressDesign],
                 limit: int = MAX_QUEUED_QUERIES) -> None:
        self.solve = solve
        self.limit = limit
        self.open = 0  # queued or being solved
        self._todo: queue.SimpleQueue[tuple[Any, DesignRequest]] = queue.SimpleQueue()
        self._done: queue.SimpleQueue[tuple[Any, DesignRequest, StressDesign | DesignReply]] = \
            queue.SimpleQueue()
        # A daemon: a solve in progress must not keep the process up after SIGTERM.
        threading.Thread(target=self._work, name="design-queries", daemon=True).start()

    def submit(self, query: Any, payload: bytes | None) -> DesignReply | None:
        try:
            req = DesignRequest.decode(payload or b"")
        except WireError as exc:
            return DesignReply(request_id="", ok=False, error=f"bad design request: {exc}")
        if self.open >= self.limit:
            return DesignReply(request_id=req.request_id, ok=False,
                               error=f"designer busy: {self.open} design queries ahead of this "
                                     "one; retry later")
        self.open += 1
        self._todo.put((query, req))
        return None

    def _work(self) -> None:
        while True:
            query, req = self._todo.get()
            try:
                out: StressDesign | DesignReply = self.solve(req)
            except Exception as exc:  # a solver blowing up must not take the service down
                out = refusal(req, exc)
            self._done.put((query, req, out))

    def finished(self) -> Iterator[tuple[Any, DesignRequest, StressDesign | DesignReply]]:
        while True:
            try:
                item = self._done.get_nowait()
            except queue.Empty:
                return
            self.open -= 1
            yield item

