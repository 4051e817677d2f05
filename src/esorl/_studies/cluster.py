"""Joining a Ray cluster for ``esorl sweep --backend ray``, with the refusals named.

Ray 2.5x and newer secure a cluster with a token (``RAY_AUTH_MODE=token``, the default): every
node and every driver must hold the same token, in ``~/.ray/auth_token`` or in the file that
``RAY_AUTH_TOKEN_PATH`` names (``ray get-auth-token --generate`` makes one on the head). A driver
without it, with another one, or with authentication disabled against a cluster that uses it is
refused by the cluster; an address where nothing listens would leave ``ray.init`` retrying for
minutes. :func:`ray_connect` turns each of these into a :class:`~esorl.ConfigError` of one line
that names the address, the cause and the Ray setting that fixes it (``esorl sweep`` exits 2).
Older Ray (no token authentication) connects as before.
"""

from __future__ import annotations

import os
import socket
from typing import Any

from esorl._base import extras
from esorl._base import validate as V
from esorl._base.errors import ConfigError

#: Where Ray's documentation explains token authentication.
TOKEN_DOCS = "https://docs.ray.io/en/latest/ray-security/token-auth.html"

#: Seconds to wait for a TCP connection to the head's GCS port before saying nothing listens.
CONNECT_TIMEOUT_S = 5.0


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``HOST:PORT`` or ``ray://HOST:PORT``; None for ``auto``/``local``."""
    rest = address.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        return None
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        return None


def check_listening(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Raise a :class:`~esorl.ConfigError` unless something accepts a TCP connection at
    ``address`` (``HOST:PORT``): Ray itself would retry the connection for minutes."""
    hp = _host_port(address)
    if hp is None:
        return
    try:
        socket.create_connection(hp, timeout=timeout).close()
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise V.fail(
            "address", address,
            f"a running Ray head there; nothing accepted a connection ({reason}). Start one with "
            f"`ray start --head --port={hp[1]}`, or give the address that `ray start` printed",
        ) from None  # fmt: skip


def refusal(address: str | None, err: BaseException) -> ConfigError:
    """The one-line :class:`~esorl.ConfigError` for a cluster that refused this driver."""
    text = str(err)
    where = address or os.environ.get("RAY_ADDRESS") or "the local cluster"
    token_file = os.environ.get("RAY_AUTH_TOKEN_PATH") or "~/.ray/auth_token"
    mode = os.environ.get("RAY_AUTH_MODE", "")
    if "RAY_AUTH_TOKEN_PATH is set but" in text:
        cause = f"the token file RAY_AUTH_TOKEN_PATH={token_file} cannot be read or is empty"
        fix = "point RAY_AUTH_TOKEN_PATH at the file holding the cluster's token"
    elif "InvalidAuthToken" in text or "incorrect" in text:
        if mode == "disabled":
            cause = "the cluster uses token authentication and RAY_AUTH_MODE=disabled here"
            fix = "unset RAY_AUTH_MODE and put the cluster's token in ~/.ray/auth_token"
        else:
            cause = f"the token in {token_file} (or $RAY_AUTH_TOKEN) is not the cluster's"
            fix = "copy the output of `ray get-auth-token` on the head node there"
    elif "has no token" in text or "no token" in text:
        cause = (
            "this machine has no Ray token, or the cluster was started with RAY_AUTH_MODE=disabled"
        )
        fix = (
            "copy the output of `ray get-auth-token` on the head node to ~/.ray/auth_token (or "
            "to a file RAY_AUTH_TOKEN_PATH names); for a cluster without authentication set "
            "RAY_AUTH_MODE=disabled here too"
        )
    else:
        first = (text.splitlines() or [type(err).__name__])[0].rstrip(".")
        cause = f"{type(err).__name__}: {first[:200]}"
        fix = "check that the head node is running (`ray status` on it) and reachable from here"
    return ConfigError(
        f"address: the Ray cluster at {where} refused this driver: {cause}; {fix} ({TOKEN_DOCS})"
    )


def ray_connect(address: str | None) -> Any:
    """The ``ray`` module, joined to the cluster at ``address`` (else Ray's own resolution:
    ``$RAY_ADDRESS``, then the cluster last started on this machine, then a new local one) unless
    this process already is. A missing Ray (:class:`~esorl.MissingExtraError`), an address where
    nothing listens and a cluster that refuses the connection (no token, a wrong one) raise a
    :class:`~esorl.ConfigError`."""
    (ray,) = extras.require("ray", "backend = 'ray'")
    if ray.is_initialized():
        return ray
    target = address or os.environ.get("RAY_ADDRESS")
    if target:
        check_listening(target)
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    except ConnectionError as err:  # ray.exceptions.AuthenticationError is one
        raise refusal(address, err) from None
    return ray
