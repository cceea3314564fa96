"""Link profiles: how the userspace proxy shapes one robot's link to the router.

A :class:`LinkProfile` gives a one-way delay with uniform jitter, a bandwidth cap, and *stalls*:
short periods, arriving at random, during which the link forwards nothing in either direction.
Zenoh runs over TCP here, and TCP turns a lost packet into a retransmission delay rather than a
lost message, so a stall is the honest stand-in for wireless loss on this machine (there is no
``tc netem``). The named profiles are chosen by ``bite experiment --link`` and ``bite chaos``.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ConfigError

__all__ = ["PROFILES", "LinkProfile", "link_profile"]


@dataclass(frozen=True, slots=True)
class LinkProfile:
    """How one link behaves: delay and jitter (ms), bandwidth (bit/s, 0 = unlimited), stalls."""

    name: str
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    bandwidth_bps: float = 0.0
    stall_rate: float = 0.0  # stalls per second (Poisson arrivals)
    stall_ms: float = 0.0  # how long each stall lasts
    doc: str = ""

    @property
    def shaped(self) -> bool:
        """True when the profile changes anything (a proxy with an unshaped profile only relays)."""
        return any((self.delay_ms, self.jitter_ms, self.bandwidth_bps, self.stall_rate))

    def describe(self) -> str:
        """A one-line summary, e.g. for a table's caption."""
        bw = f"{self.bandwidth_bps / 1e6:g} Mb/s" if self.bandwidth_bps else "unlimited"
        stalls = f"{self.stall_rate:g}/s x {self.stall_ms:g} ms" if self.stall_rate else "none"
        return f"{self.name}: delay {self.delay_ms:g} ms + 0..{self.jitter_ms:g} ms jitter, {bw}, stalls {stalls}"


PROFILES: dict[str, LinkProfile] = {
    p.name: p
    for p in (
        LinkProfile("loopback", doc="no shaping: the proxy only relays (its own cost is the baseline)"),
        LinkProfile(
            "wifi-80211b",
            delay_ms=3.0,
            jitter_ms=25.0,
            bandwidth_bps=5.5e6,
            stall_rate=0.2,
            stall_ms=150.0,
            doc="802.11b as the paper's AIBOs used it: a few to tens of ms, about 5.5 Mb/s, rare stalls",
        ),
        LinkProfile(
            "lossy",
            delay_ms=20.0,
            jitter_ms=60.0,
            bandwidth_bps=1e6,
            stall_rate=1.0,
            stall_ms=400.0,
            doc="a poor wireless link: tens of ms with jitter, 1 Mb/s, a 400 ms stall about every second",
        ),
    )
}


def link_profile(name: str) -> LinkProfile:
    """The profile called ``name``; :class:`ConfigError` listing the known ones otherwise."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ConfigError(f"unknown link profile {name!r}; known: {', '.join(PROFILES)}") from None
