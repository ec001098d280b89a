"""CurveZMQ between machines: key pairs, the allow-list of clients, and who must use them.

Loopback needs nothing. A daemon that binds any other address needs its key
pair and an allow-list of client public keys (``[network]
server_secret_key``, ``allowed_clients``) and refuses to start without them.
A client uses its own key pair and the daemons' public key
(``client_secret_key``, ``server_public_key``). The handshake encrypts the
link and authenticates both ends: a client with no key, or with a key not on
the list, gets no stream and no command -- the connection is refused before
any message. ``singulate keys DIR`` makes the files (pyzmq's ``zmq.auth``
certificates). Paths in the config are relative to the config file's folder.
"""

from __future__ import annotations

import ipaddress
import shutil
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator


KEYS_HINT = ("make them with `singulate keys DIR` and name them in [network] of the config"
             " (README.md, 'Two machines: robot PC and operator laptop')")


class AuthError(ValueError):
    """Keys missing, unreadable or not matching what the network needs; one line for the operator."""


def endpoint_host(endpoint: str) -> str | None:
    """The host of a tcp:// endpoint, or None for inproc/ipc."""
    url = urlsplit(endpoint)
    return url.hostname if url.scheme == "tcp" else None


def is_loopback(host: str | None) -> bool:
    """True for 127.0.0.0/8, ::1, localhost (and inproc/ipc, which never leave the machine)."""
    if host is None or host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False   # a name, 0.0.0.0, * : reachable from elsewhere


@dataclass(frozen=True)
class ServerKeys:
    """A daemon's key pair and the folder of client public keys it lets in."""

    public: bytes
    secret: bytes
    allowed: Path

    def apply(self, sock: zmq.Socket) -> None:
        """Make ``sock`` a CURVE server (before bind); clients are checked against ``allowed``."""
        _start_authenticator(self.allowed)
        sock.curve_secretkey = self.secret
        sock.curve_publickey = self.public
        sock.curve_server = True


@dataclass(frozen=True)
class ClientKeys:
    """A client's key pair and the public key of the daemons it talks to."""

    public: bytes
    secret: bytes
    server_public: bytes

    def apply(self, sock: zmq.Socket) -> None:
        """Make ``sock`` a CURVE client (before connect)."""
        sock.curve_secretkey = self.secret
        sock.curve_publickey = self.public
        sock.curve_serverkey = self.server_public


def _path(cfg, value: str) -> Path:
    p = Path(value).expanduser()
    source = Path(getattr(cfg, "source", "defaults"))
    return p if p.is_absolute() or not source.is_file() else source.parent / p


def _key_pair(path: Path, key: str) -> tuple[bytes, bytes]:
    try:
        public, secret = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise AuthError(f"network.{key} = {str(path)!r}: cannot read a key from it ({exc}); {KEYS_HINT}") from None
    if not secret:
        raise AuthError(f"network.{key} = {str(path)!r} holds no secret key: name the .key_secret file")
    return public, secret


def server_keys(cfg) -> ServerKeys | None:
    """The daemons' keys from ``[network]``, or None when none are configured (loopback only)."""
    net = cfg.network
    if not net.server_secret_key:
        return None
    public, secret = _key_pair(_path(cfg, net.server_secret_key), "server_secret_key")
    if not net.allowed_clients:
        raise AuthError(f"network.server_secret_key is set but network.allowed_clients is not: "
                        f"name the folder of client public keys; {KEYS_HINT}")
    allowed = _path(cfg, net.allowed_clients)
    if not allowed.is_dir() or not any(allowed.glob("*.key")):
        raise AuthError(f"network.allowed_clients = {str(allowed)!r} is no folder of client public keys (*.key);"
                        f" {KEYS_HINT}")
    return ServerKeys(public, secret, allowed)


def client_keys(cfg) -> ClientKeys | None:
    """This machine's client keys from ``[network]``, or None when none are configured."""
    net = cfg.network
    if not net.client_secret_key and not net.server_public_key:
        return None
    if not (net.client_secret_key and net.server_public_key):
        raise AuthError("network.client_secret_key and network.server_public_key go together: set both")
    public, secret = _key_pair(_path(cfg, net.client_secret_key), "client_secret_key")
    try:
        server_public, _ = zmq.auth.load_certificate(_path(cfg, net.server_public_key))
    except (OSError, ValueError) as exc:
        raise AuthError(f"network.server_public_key = {net.server_public_key!r}: cannot read it ({exc})") from None
    return ClientKeys(public, secret, server_public)


def require_keys_off_loopback(endpoint: str, keys, who: str) -> None:
    """Refuse to bind or connect ``endpoint`` beyond loopback without keys."""
    if keys is None and not is_loopback(endpoint_host(endpoint)):
        raise AuthError(f"{who}: {endpoint} is not loopback, so the link needs CurveZMQ keys; {KEYS_HINT}")


_auth_lock = threading.Lock()
_authenticators: dict[int, ThreadAuthenticator] = {}


def _start_authenticator(allowed: Path) -> None:
    """One ZAP handler per context (all daemons of a process share one), checking the allow-list."""
    ctx = zmq.Context.instance()   # the process's one context (streams.context): its ZAP handler
    with _auth_lock:
        auth = _authenticators.get(id(ctx))
        if auth is None:
            auth = ThreadAuthenticator(ctx)
            auth.start()
            _authenticators[id(ctx)] = auth
        auth.configure_curve(domain="*", location=str(allowed))


# ---------------------------------------------------------------- singulate keys

def add_keys_arguments(p) -> None:
    p.add_argument("dir", help="folder for the keys (made if missing), e.g. keys")
    p.add_argument("--client", default="client", metavar="NAME",
                   help="name of the client key pair to make and allow (default: client); run again with "
                        "another name for a second client machine")


def make_keys(folder: Path, client: str = "client") -> dict[str, Path]:
    """The daemons' key pair (once), a client key pair ``client``, and the allow-list with it.

    Never overwrites a key: an existing pair is kept (a client name already used is an error).
    """
    folder.mkdir(parents=True, exist_ok=True)
    allowed = folder / "allowed_clients"
    allowed.mkdir(exist_ok=True)
    made = {}
    if not (folder / "server.key_secret").exists():
        zmq.auth.create_certificates(folder, "server")
    if (folder / f"{client}.key_secret").exists():
        raise AuthError(f"{folder / (client + '.key_secret')} exists: not overwritten (pick another --client name)")
    zmq.auth.create_certificates(folder, client)
    shutil.copy(folder / f"{client}.key", allowed / f"{client}.key")
    for secret in folder.glob("*.key_secret"):
        secret.chmod(0o600)
    made.update(server_secret=folder / "server.key_secret", server_public=folder / "server.key",
                client_secret=folder / f"{client}.key_secret", allowed=allowed)
    return made


def run_keys(args) -> int:
    try:
        made = make_keys(Path(args.dir), args.client)
    except (AuthError, OSError) as exc:
        print(f"singulate keys: {exc}", file=sys.stderr)
        return 2
    print(f"""Keys in {args.dir}/. The secret files (*.key_secret) never leave the machine they are for.

On the robot PC, in the daemons' config:
  [network]
  host = "0.0.0.0"                                  # or the robot PC's address on the lab network
  server_secret_key = "{made['server_secret']}"
  allowed_clients = "{made['allowed']}"
  client_secret_key = "{made['client_secret']}"     # for status / tap / call on the robot PC itself
  server_public_key = "{made['server_public']}"

On the operator laptop, copy {made['client_secret']} and {made['server_public']} and set:
  [network]
  host = "ROBOT_PC_ADDRESS"
  client_secret_key = "{Path(made['client_secret']).name}"
  server_public_key = "{Path(made['server_public']).name}"
""")
    return 0
