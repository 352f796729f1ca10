"""A pass's legs planned ahead on a second core while the arm follows the earlier ones.

A leg's geometry (its tip path on the free-space graph, the nostril-pivot shafts
along it and their orientations: the legs of
:func:`endonav.planning.pass_plan.plan_pass`) depends on the two stops it joins
and on nothing else the pass decides; the arm's sequential IK along the legs is
what must go in order. So a forked child walks the pass's stops ahead of the
caller, planning each leg's geometry as the caller would (from the last stop
reached; a stop whose leg fails is left out where the caller would leave it
out), while the caller follows the legs with the arm and takes each leg the
child has planned between the two stops it joins. A pipeline: the caller's share
is the IK; the geometry of the next legs is ready, or being made, when it gets
there. Where the geometry is the slower part (a thin scope's legs, with many
detours), the caller catches the child up; rather than wait for the leg the
child is planning, it plans the last stop's leg not yet claimed itself
(assuming no stop before it is left out), and the child, reaching a leg the
caller has claimed, takes the caller's outcome for it instead of planning it.

The caller publishes where it is (the stop it plans next and the stops reached),
so the child starts again from there when the caller has gone another way (a
stop left out because the arm cannot follow its leg, which the child does not
know) or has overtaken it. Legs the child planned once are not planned again
(a restart walks through what it knows).

Same inputs, same code, same plan as planning every leg in line: the child is
forked with everything the caller has built and sends each finished leg back
pickled (floats exact), or the :class:`~endonav.errors.EndoNavError` it raised.
That holds because a leg depends on nothing the legs planned before it found:
``plan_pass`` plans every leg from what was known of the nodes' shaft
reachability when the pass began (A*'s detours follow what is known) and keeps
what the legs it uses found once the pass ends, whoever planned them and when. A leg the child could not plan
for another reason, or could not send, is planned by the caller, which then
meets what the child met; a child that dies leaves the caller to plan the rest.

Linux (fork) only, and only from a process that may have children (not a Dask
worker): :func:`legs_ahead_possible`.
"""

from __future__ import annotations

import os
import pickle
import time
from collections.abc import Callable, Collection

from endonav.errors import EndoNavError
from endonav.forking import can_fork, fork_context

__all__ = ["LEGS_AHEAD_MIN_STOPS", "LegsAhead", "legs_ahead_possible"]

#: Fewer stops than this and a pass is planned in line: forking the child costs about 10 ms with a
#: head's volumes in memory, more than the one or two legs it would plan.
LEGS_AHEAD_MIN_STOPS = 6

#: How often an idle child (every stop walked) looks whether the caller went another way, seconds.
_IDLE_POLL_S = 0.002

#: ``(from, to)`` of a leg as one integer (``from`` is -1 for the pass's start).
_STRIDE = 4096

# The caller's outcome of a leg it claimed (``LegsAhead._outcomes``).
_PENDING, _PLANNED, _FAILED, _UNKNOWN = 0, 1, 2, 3


def _code(a: int, b: int) -> int:
    return (a + 1) * _STRIDE + b


def legs_ahead_possible() -> bool:
    """Whether a child can plan legs here: Linux, at least two CPUs, not a daemonic process."""
    return can_fork() and (os.cpu_count() or 1) >= 2


def _sendable(exc: BaseException) -> EndoNavError | None:
    """``exc`` if it comes back from pickling as itself (type and message), else None."""
    if not isinstance(exc, EndoNavError):
        return None  # not a planning outcome: the caller meets it itself
    try:
        back = pickle.loads(pickle.dumps(exc))
    except Exception:  # noqa: BLE001 - an exception whose constructor pickling cannot call
        return None
    return exc if type(back) is type(exc) and str(back) == str(exc) else None


def _read_place(place) -> tuple[int, tuple[int, ...]]:
    """The caller's published place: the stop before the one it plans next, and the stops reached."""
    n = int(place[1])
    return int(place[0]), tuple(int(v) for v in place[2:2 + n])


def _callers_outcome(b: int, outcomes, place, f: int) -> int:
    """The caller's outcome of the leg into ``b`` from ``b - 1``, waiting while it is pending but only as long
    as the caller stays where it was (``f``): else :data:`_PENDING` (look again where the caller is)."""
    while outcomes[b] == _PENDING and int(place[0]) == f:
        time.sleep(_IDLE_POLL_S)
    return int(outcomes[b])


def _walk(plan_leg, n_stops: int, optional: frozenset, conn, place, busy, claimed, callers) -> None:
    """The child: walk the stops as the caller does, sending ``((from, to), leg, error)`` for each leg."""
    outcome: dict[tuple[int, int], bool] = {}  # (from, to) -> whether the leg was planned
    about_to: dict[int, tuple[int, ...]] = {}  # stop j -> the stops reached when the leg into j + 1 was next
    reached: list[int] = []
    j = 0
    try:
        while True:
            f, theirs = _read_place(place)
            if f >= -1 and (j <= f or about_to.get(f) != theirs):
                j, reached = f + 1, list(theirs)  # overtaken, or the caller went another way: go on from there
            if j >= n_stops:
                time.sleep(_IDLE_POLL_S)  # every stop walked: only a caller going another way needs more
                continue
            about_to[j - 1] = tuple(reached)
            key = (reached[-1] if reached else -1, j)
            if key not in outcome and key[0] == j - 1 and j >= claimed.value:
                theirs_ok = _callers_outcome(j, callers, place, f)  # the caller plans this one
                if theirs_ok == _PENDING:
                    continue  # the caller moved on meanwhile: first see whether its way is still this one
                if theirs_ok != _UNKNOWN:
                    outcome[key] = theirs_ok == _PLANNED
            if key not in outcome:
                busy.value = _code(*key)
                leg = error = None
                try:
                    leg = plan_leg(*key)
                except Exception as exc:  # noqa: BLE001 - sent when it is a planning outcome (see _sendable)
                    error = _sendable(exc)
                try:
                    conn.send((key, leg, error))
                except Exception:  # noqa: BLE001 - an answer that does not pickle: the caller plans it
                    conn.send((key, None, None))
                busy.value = -1
                outcome[key] = leg is not None
                if leg is None and error is None:
                    j = n_stops  # what the caller does next is not known here: wait for it to say
                    continue
            if outcome[key]:
                reached.append(j)
                j += 1
            elif j in optional:
                j += 1  # left out, as the caller leaves an optional stop no leg reaches
            elif reached and reached[-1] in optional:
                reached.pop()  # the optional stop before it is left out instead, and the leg tried again
            else:
                j = n_stops  # the caller stops the pass here
    finally:
        conn.close()


class LegsAhead:
    """A child planning the legs of a pass ahead of the caller (see the module docstring).

    Parameters
    ----------
    plan_leg : callable
        ``plan_leg(a, b)``: the leg from stop ``a`` (-1: the pass's start) into stop ``b``,
        raising what planning it raises; called in the child, and in the caller for the legs
        it plans from the end while it would wait. Its answer must not depend on which legs
        were planned before it in the process (``plan_pass`` plans each from the pass's
        starting knowledge of the shafts).
    n_stops : int
    optional : collection of int
        The stops that are left out when no leg reaches them.

    Use as a context manager or call :meth:`close`; before planning toward a stop, tell
    :meth:`at` where the caller is, then :meth:`take` the child's leg.
    """

    def __init__(self, plan_leg: Callable[[int, int], object], n_stops: int, optional: Collection[int] = ()):
        ctx = fork_context()
        # where the caller is: [stop before the one it plans next, how many stops reached, the stops...]
        self._place = ctx.Array("i", [-2, 0] + [0] * n_stops, lock=False)
        self._busy = ctx.Value("q", -1, lock=False)  # the leg the child is planning (``_code``)
        # The caller's legs from the end: stop b >= claimed has its leg from b - 1 planned by the caller,
        # with the outcome in outcomes[b].
        self._claimed = ctx.Value("i", n_stops, lock=False)
        self._outcomes = ctx.Array("b", n_stops, lock=False)
        self._receive, send = ctx.Pipe(duplex=False)
        self._child = ctx.Process(target=_walk, args=(plan_leg, n_stops, frozenset(optional), send, self._place,
                                                      self._busy, self._claimed, self._outcomes),
                                  name="endonav-legs-ahead", daemon=True)
        self._plan_leg = plan_leg
        self._mine: dict[tuple[int, int], tuple[object, object]] = {}
        self._child.start()
        send.close()  # the child holds the sending end: EOF here means it is gone
        self._answers: dict[tuple[int, int], tuple[object, object]] = {}
        self._gone = False
        self.taken = 0  # legs planned ahead (by the child, or here from the end) that the caller took

    def _read(self, block: bool) -> None:
        """Store the child's answers so far (``block``: wait for at least one)."""
        while not self._gone and (block or self._receive.poll()):
            block = False
            try:
                key, leg, error = self._receive.recv()
            except (EOFError, OSError):
                self._gone = True
                return
            self._answers[key] = (leg, error)

    def at(self, before: int, reached: list[int]) -> None:
        """The caller plans toward stop ``before + 1`` next, having reached ``reached`` (stop indices)."""
        self._place[1] = 0  # (a half-written place reads as another way: at worst the child restarts)
        self._place[2:2 + len(reached)] = reached
        self._place[0] = before
        self._place[1] = len(reached)

    def take(self, a: int, b: int) -> tuple[object, object] | None:
        """The child's ``(leg, error)`` from stop ``a`` into stop ``b``, waiting while it plans that leg.

        None: the child has not planned it (plan it in the caller); else exactly one of
        ``leg`` and ``error`` is set, unless the child met something that is not a planning
        outcome (both None: plan it in the caller too).
        """
        if self._receive.closed:
            return None
        got = self._mine.pop((a, b), None)
        if got is None:
            self._read(block=False)
            while (a, b) not in self._answers and not self._gone and self._busy.value == _code(a, b):
                # it is planning this very leg: rather than wait, plan one from the end (else wait)
                self._read(block=not self._plan_from_the_end())
            self._read(block=False)  # an answer sent just before the child said it was done with it
            got = self._answers.pop((a, b), None)
        if got is None or (got[0] is None and got[1] is None):
            return None
        self.taken += got[0] is not None
        return got

    def _plan_from_the_end(self) -> bool:
        """Plan the leg into the last stop not yet claimed, from the stop before it, here; False: none is
        far enough ahead of the child (two stops beyond the one it plans)."""
        busy = int(self._busy.value)
        b = int(self._claimed.value) - 1
        if busy < 0 or b < busy % _STRIDE + 2:
            return False
        self._claimed.value = b  # before planning it: the child reaching it waits for this outcome
        outcome = _UNKNOWN  # (something else went wrong: the child plans it, and the caller if it asks for it)
        try:
            self._mine[(b - 1, b)] = (self._plan_leg(b - 1, b), None)
            outcome = _PLANNED
        except EndoNavError as exc:
            self._mine[(b - 1, b)] = (None, exc)
            outcome = _FAILED
        except Exception:  # noqa: BLE001 - met again in line if the pass ever asks for this leg
            pass
        self._outcomes[b] = outcome
        return True

    def close(self) -> None:
        """End the child (the legs it has not sent are not wanted any more); again: nothing."""
        if self._receive.closed:
            return
        if self._child.is_alive():
            self._child.terminate()
        self._child.join(timeout=5.0)
        self._receive.close()
        self._gone = True

    def __enter__(self) -> "LegsAhead":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
