"""Where webhooks may go: never inside the plant's network unless an administrator allows it.

A receiver is refused when the address the dispatcher would connect to is loopback,
link-local, private, multicast, reserved, unspecified or otherwise not globally routable
(IPv4 embedded in IPv6 included), unless its host name or a network holding the address is
allowed (``PLUGWATCH_WEBHOOK_ALLOW_PRIVATE``). The check runs on the address actually
connected to: :class:`GuardedTransport` resolves the name, checks every address and connects to
a checked one, so a name that resolves to a public address when the subscription is made and to
127.0.0.1 when the message is sent (DNS rebinding) is refused too. TLS still verifies the
certificate against the host name.
"""

from __future__ import annotations

import ipaddress
import re
import socket
import typing
from dataclasses import dataclass
from urllib.parse import urlsplit

import httpcore
import httpx

IPAddress = ipaddress.IPv4Address | ipaddress.IPv6Address
IPNetwork = ipaddress.IPv4Network | ipaddress.IPv6Network

_HOST_NAME = re.compile(r"^(?=.{1,253}$)([a-z0-9_]([a-z0-9_-]{0,61}[a-z0-9_])?\.)*"
                        r"[a-z0-9_]([a-z0-9_-]{0,61}[a-z0-9_])?$")
_NAT64 = ipaddress.IPv6Network("64:ff9b::/96")


class DestinationRefused(httpcore.ConnectError):
    """A receiver address the policy refuses; its message is safe to show an administrator
    (it names the host and the kind of address, never a port or a service's answer)."""


@dataclass(frozen=True, slots=True)
class DestinationPolicy:
    """Host names and networks a webhook may reach although they are not public."""

    hosts: frozenset[str] = frozenset()
    networks: tuple[IPNetwork, ...] = ()

    @classmethod
    def parse(cls, text: str) -> DestinationPolicy:
        """``"receiver.plant.local, 10.20.0.0/16, 127.0.0.1"``: names and networks (CIDR, or
        one address); raise ValueError naming a bad entry."""
        hosts, networks = set(), []
        for entry in (part.strip().lower() for part in text.split(",")):
            if not entry:
                continue
            try:
                networks.append(ipaddress.ip_network(entry, strict=False))
                continue
            except ValueError:
                pass
            if not _HOST_NAME.match(entry.rstrip(".")):
                raise ValueError(f"{entry!r} is neither a host name nor a network "
                                 "(10.0.0.0/8, 192.168.1.20)")
            hosts.add(entry.rstrip("."))
        return cls(frozenset(hosts), tuple(networks))

    def host_allowed(self, host: str) -> bool:
        return host.lower().rstrip(".") in self.hosts

    def refusal(self, host: str, address: str) -> str | None:
        """Why connecting to ``address`` (which ``host`` resolved to) is refused, or None.
        A name's address is not shown: the delivery log must not map the inside network."""
        if self.host_allowed(host):
            return None
        ip = ipaddress.ip_address(address.split("%", 1)[0])
        judged = _embedded_ipv4(ip) or ip
        kind = address_kind(judged)
        if kind is None or any(judged in net for net in self.networks):
            return None
        what = (f"{address} is a {kind} address" if host == address
                else f"{host} resolves to a {kind} address")
        return f"{what}; allow it with PLUGWATCH_WEBHOOK_ALLOW_PRIVATE if the receiver lives there"

    def check_url(self, url: str) -> None:
        """Refuse, before anything is stored, what can be judged without resolving a name:
        a literal address the policy refuses, and ``localhost`` names (always loopback)."""
        host = (urlsplit(url).hostname or "").lower().rstrip(".")
        if self.host_allowed(host):
            return
        if host == "localhost" or host.endswith(".localhost"):
            raise ValueError(f"{host} is a loopback name; allow it with "
                             "PLUGWATCH_WEBHOOK_ALLOW_PRIVATE if the receiver lives there")
        try:
            ipaddress.ip_address(host)
        except ValueError:
            return  # a name: judged on every connection, by the address it resolves to
        reason = self.refusal(host, host)
        if reason:
            raise ValueError(reason)


def address_kind(ip: IPAddress) -> str | None:
    """The kind of non-public address ``ip`` is (``loopback``, ``private`` ...), or None for a
    public one; IPv4 carried in IPv6 (mapped, 6to4, NAT64) is judged as the IPv4 address.

    >>> address_kind(ipaddress.ip_address("169.254.169.254")), address_kind(
    ...     ipaddress.ip_address("::ffff:10.0.0.1")), address_kind(ipaddress.ip_address("1.1.1.1"))
    ('link-local', 'private', None)
    """
    ip = _embedded_ipv4(ip) or ip
    for kind in ("loopback", "link_local", "multicast", "unspecified", "reserved", "private"):
        if getattr(ip, f"is_{kind}"):
            return kind.replace("_", "-")
    if isinstance(ip, ipaddress.IPv6Address) and ip.is_site_local:
        return "site-local"
    return None if ip.is_global else "non-public"


def _embedded_ipv4(ip: IPAddress) -> ipaddress.IPv4Address | None:
    if not isinstance(ip, ipaddress.IPv6Address):
        return None
    if ip.ipv4_mapped is not None:
        return ip.ipv4_mapped
    if ip.sixtofour is not None:
        return ip.sixtofour
    if ip in _NAT64:
        return ipaddress.IPv4Address(int(ip) & 0xFFFFFFFF)
    return None


class GuardedBackend(httpcore.SyncBackend):
    """httpcore's socket backend, connecting only to addresses the policy admits."""

    def __init__(self, policy: DestinationPolicy) -> None:
        self.policy = policy

    def connect_tcp(self, host: str, port: int, timeout: float | None = None,
                    local_address: str | None = None,
                    socket_options: typing.Iterable[httpcore.SOCKET_OPTION] | None = None,
                    ) -> httpcore.NetworkStream:
        try:
            found = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except (socket.gaierror, UnicodeError):
            raise DestinationRefused(f"{host} does not resolve") from None
        addresses = list(dict.fromkeys(str(info[4][0]) for info in found))
        reasons = [self.policy.refusal(host, a) for a in addresses]
        admitted = [a for a, reason in zip(addresses, reasons, strict=True) if reason is None]
        if not admitted:
            raise DestinationRefused(next(r for r in reasons if r))
        error: httpcore.ConnectError | httpcore.ConnectTimeout | None = None
        for address in admitted:
            try:
                return super().connect_tcp(address, port, timeout, local_address,
                                           socket_options)
            except (httpcore.ConnectError, httpcore.ConnectTimeout) as failed:
                error = failed
        assert error is not None
        raise error


class GuardedTransport(httpx.HTTPTransport):
    """httpx's transport over :class:`GuardedBackend` (no proxies: a proxy would connect
    wherever it is told, past the check)."""

    def __init__(self, policy: DestinationPolicy) -> None:
        super().__init__(trust_env=False)
        self._pool = httpcore.ConnectionPool(
            ssl_context=httpx.create_ssl_context(trust_env=False),
            network_backend=GuardedBackend(policy))

