"""Ownership of structures on a zenoh network: each running instance holds a liveliness token per
structure it serves, hysid/_owner/<structure>/<claim>, and a structure has at most one owner."""

from __future__ import annotations

import time

import zenoh

from hysid_service.schema import ALL, OWNER


class OwnershipError(RuntimeError):
    """Another running instance owns a structure this one was asked to serve; the message names it."""


def _claims(session: zenoh.Session, structure: str, timeout: float) -> list[tuple[str, str]]:
    """(structure chunk, claim) of every live owner token that conflicts with serving `structure`."""
    selectors = [f"{OWNER}/**"] if structure == ALL else [f"{OWNER}/{structure}/*", f"{OWNER}/{ALL}/*"]
    found = []
    for sel in selectors:
        for reply in session.liveliness().get(sel, timeout=timeout):
            if reply.ok is not None:
                parts = str(reply.ok.key_expr).split("/")
                found.append((parts[2], parts[3]))
    return found


def claim(session: zenoh.Session, structures: list[str] | None, instance: str, settle: float = 0.5,
          timeout: float = 2.0) -> list:
    """Declare this instance's tokens, then look for other owners of the same structures.

    Both of two instances started together see each other; the earlier claim (start time, then
    instance id) keeps the structure, the later one gets OwnershipError naming the owner, and its
    tokens are undeclared. Returns the tokens (undeclare them to give the structures up).
    """
    mine = f"{time.time_ns():020d}-{instance}"
    names = structures or [ALL]
    tokens = [session.liveliness().declare_token(f"{OWNER}/{s}/{mine}") for s in names]
    time.sleep(settle)  # let the tokens reach the routers before asking
    try:
        for s in names:
            for owned, other in _claims(session, s, timeout):
                if other != mine and other < mine:
                    what = "every structure" if owned == ALL else f"structure {owned!r}"
                    raise OwnershipError(f"{what} is already served by instance {other.split('-', 1)[1]} "
                                         f"(liveliness token {OWNER}/{owned}/{other}); this instance does not start")
    except BaseException:
        for t in tokens:
            t.undeclare()
        raise
    return tokens
