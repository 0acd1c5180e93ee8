"""One store per zenoh network: each running instance holds a liveliness token hysid/_store/<store>/<instance>
naming its store, and refuses to start beside an instance of another store (two stores behind one router
would split a structure's records between them). Instances of one store are alike: none owns a structure."""

from __future__ import annotations

import time

import zenoh

from hysid_service.schema import STORES


class OwnershipError(RuntimeError):
    """An instance of another store runs on the same network; the message names it."""


def join(session: zenoh.Session, store_id: str, instance: str, settle: float = 0.5, timeout: float = 2.0) -> list:
    """Declare this instance's token, then look for instances of other stores: OwnershipError naming one
    (the token is undeclared). Returns the token (undeclare it to leave)."""
    token = session.liveliness().declare_token(f"{STORES}/{store_id}/{instance}")
    time.sleep(settle)  # let the token reach the routers before asking
    try:
        for reply in session.liveliness().get(f"{STORES}/**", timeout=timeout):
            if reply.ok is None:
                continue
            other_store, other = str(reply.ok.key_expr).split("/")[2:4]
            if other_store != store_id:
                raise OwnershipError(f"instance {other} serves another store ({other_store}; this one is {store_id}) "
                                     f"on this network (liveliness token {reply.ok.key_expr}): every instance on one "
                                     "network must share one store (a PostgreSQL database); this instance does not "
                                     "start")
    except BaseException:
        token.undeclare()
        raise
    return [token]
