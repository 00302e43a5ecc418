"""Who may do what on the web view, decided per request before any handler runs.

Viewing is open to whoever reaches the port (loopback by default). Everything else needs three
things: a Host header naming this view (a DNS-rebinding page names its own host), no foreign
Origin (a cross-site page's request carries its origin; a same-origin fetch ours), and the token
in the ``X-Trackd-Token`` header. A cross-site page cannot set that header without a CORS
preflight, which this server never answers, and a cookie is never consulted: that is the CSRF
protection. Each refusal is logged once per peer address and reason, and counted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from trackd.logsetup import get_logger
from trackd.web.token import TOKEN_HEADER

log = get_logger("trackd.web")

#: Refusal reasons, as counted in ``counters`` (``refused_<reason>``).
REASONS = ("host", "origin", "token")


@dataclass(frozen=True, slots=True)
class Refusal:
    status: int
    reason: str
    message: str


def host_name(header: str | None) -> str | None:
    """The name part of a Host header ("[::1]:8080" -> "::1"); None when absent or malformed."""
    if not header:
        return None
    value = header.strip().lower()
    if value.startswith("["):
        end = value.find("]")
        return value[1:end] if end > 0 else None
    name, _, port = value.partition(":")
    if port and not port.isdigit():
        return None
    return name or None


class Guard:
    def __init__(self, hosts: set[str], token_matches: Callable[[str | None], bool]) -> None:
        self.hosts = hosts
        self.token_matches = token_matches
        self.counters: dict[str, int] = {f"refused_{r}": 0 for r in REASONS}
        self._logged: set[tuple[str, str]] = set()

    def check_view(self, host: str | None, origin: str | None) -> Refusal | None:
        """Reading: the Host must be ours (what a rebinding page cannot fake), and a page from
        elsewhere may not subscribe to the stream."""
        name = host_name(host)
        if name is None or name not in self.hosts:
            return Refusal(403, "host", f"Host {host if host is None else host[:100]!r} is not this view's; use http://127.0.0.1:PORT/ (docs/webview.md)")
        if origin is not None and origin.lower() not in _own_origins(host or ""):
            return Refusal(403, "origin", f"requests from {origin[:100]!r} are refused; open the page itself")
        return None

    def check_control(self, host: str | None, origin: str | None, fetch_site: str | None, token: str | None) -> Refusal | None:
        refusal = self.check_view(host, origin)
        if refusal is not None:
            return refusal
        if fetch_site is not None and fetch_site not in ("same-origin", "none"):
            return Refusal(403, "origin", f"a {fetch_site} request may not control the robot")
        # The token is ASCII: anything else (a header's bytes above 127 arrive as surrogates)
        # is a wrong one, refused before it reaches a comparison that needs ASCII.
        if token is not None and not (token.isascii() and token.isprintable()):
            return Refusal(401, "token", f"a wrong {TOKEN_HEADER} header (not printable ASCII); the token is in the "
                           "daemon's web.token file (docs/webview.md)")
        if not self.token_matches(token):
            what = "no" if token is None else "a wrong"
            return Refusal(401, "token", f"{what} {TOKEN_HEADER} header; the token is in the daemon's web.token file (docs/webview.md)")
        return None

    def refused(self, peer: str, refusal: Refusal) -> None:
        self.counters[f"refused_{refusal.reason}"] += 1
        # Bounded: a local user can send from any of 127/8's addresses; past that many, only counted.
        if (peer, refusal.reason) not in self._logged and len(self._logged) < 256:
            self._logged.add((peer, refusal.reason))
            log.warning("web request refused (further ones from this peer are counted)",
                        peer=peer, reason=refusal.reason, detail=refusal.message)


def _own_origins(host: str) -> set[str]:
    host = host.strip().lower()
    return {f"http://{host}", f"https://{host}"}
