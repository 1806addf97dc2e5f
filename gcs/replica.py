"""Who this service replica is, as written into the leases it holds, and whether a holder on this host is gone.

An owner id is ``host/pid-namespace/pid/token``: the token makes every start unique, the rest lets a
replica restarted on the same host take back its dead predecessor's work at once instead of waiting
for the lease to run out (a PID is only meaningful inside its own PID namespace, hence the namespace).
"""

from __future__ import annotations

import logging
import os
import secrets
import socket
from collections.abc import Callable, Sequence


def _pid_namespace() -> str:
    try:
        return str(os.stat("/proc/self/ns/pid").st_ino)
    except OSError:
        return "-"


def new_owner_id() -> str:
    """A fresh id for this process's leases (one per runner start)."""
    return f"{socket.gethostname()[:100]}/{_pid_namespace()}/{os.getpid()}/{secrets.token_hex(4)}"


def gone_here(owner: str) -> bool:
    """True only when ``owner`` ran on this host, in this PID namespace, and its process no longer exists.

    Anything else (another host, another namespace, an unreadable id, a PID now reused) is False: the
    lease's expiry decides.
    """
    parts = owner.split("/")
    if len(parts) != 4 or parts[0] != socket.gethostname()[:100] or parts[1] != _pid_namespace():
        return False
    try:
        pid = int(parts[2])
    except ValueError:
        return False
    if pid == os.getpid():
        return False  # our own earlier runner start: same process, so not a crash (a restart calls requeue)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def lost_leases(renew: Callable[[Sequence[str]], set[str]], ids: Sequence[str], log: logging.Logger,
                failure: str) -> set[str]:
    """One heartbeat of a lease holder: renew ``ids``, return those another replica took over. A failed
    renewal is logged (``failure``) and loses nothing: the next beat tries again, the lease outlasts a miss."""
    if not ids:
        return set()
    try:
        held = renew(ids)
    except Exception:
        log.exception(failure)
        return set()
    return set(ids) - held
