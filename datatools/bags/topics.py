"""Which topic plays which role (image, odometry, GPS, command, IMU).

Order of precedence per role: an explicit ``--<role>-topic`` (``none`` switches an optional role off),
then the ``--profile`` names (the first one present with a fitting type), then auto-detection by message
type, which succeeds only when exactly one topic with messages has a fitting type. Image and odometry are
required; the others are optional (absent -> NaN columns).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from datatools.bags import messages as m
from datatools.bags.containers import TopicInfo
from datatools.bags.errors import TopicError

ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "image": (m.COMPRESSED_IMAGE, m.RAW_IMAGE),
    "odom": (m.ODOMETRY,),
    "gps": (m.NAVSATFIX,),
    "cmd": (m.TWIST, m.TWIST_STAMPED),
    "imu": (m.IMU,),
}
REQUIRED_ROLES = ("image", "odom")
ROLES = tuple(ROLE_TYPES)

# Names as published by the datasets' robots. recon/badgr: the Jackal stack of RECON and BADGR; scand and
# tartan_drive: as in the GNM/ViNT data-processing config; sacson: likewise (not checked against a real bag).
PROFILES: dict[str, dict[str, tuple[str, ...]]] = {
    "generic": {},
    "recon": {
        "image": ("/cam_left/image_raw/compressed", "/cam_left/image_raw"),
        "gps": ("/navsat/fix",),
        "odom": ("/odometry/filtered",),
        "cmd": ("/cmd_vel",),
    },
    "scand": {
        "image": ("/image_raw/compressed", "/camera/rgb/image_raw/compressed"),
        "odom": ("/odom", "/jackal_velocity_controller/odom"),
        "gps": ("/navsat/fix",),
        "cmd": ("/cmd_vel", "/jackal_velocity_controller/cmd_vel"),
    },
    "sacson": {
        "image": ("/fisheye_image/compressed",),
        "odom": ("/odometry",),
    },
    "tartan_drive": {
        "image": ("/multisense/left/image_rect_color",),
        "odom": ("/odometry/filtered_odom",),
        "cmd": ("/cmd",),
        "imu": ("/multisense/imu/imu_data",),
    },
}
PROFILES["badgr"] = PROFILES["recon"]


@dataclass(frozen=True)
class TopicChoice:
    """The topics a conversion reads; ``None`` for an optional role that is absent."""

    image: str
    odom: str
    gps: str | None
    cmd: str | None
    imu: str | None
    types: dict[str, str]
    """Topic -> normalised message type, for the chosen topics."""

    def topics(self) -> list[str]:
        return [t for t in (self.image, self.odom, self.gps, self.cmd, self.imu) if t is not None]

    def role_of(self) -> dict[str, str]:
        out = {}
        for role in ROLES:
            topic = getattr(self, role)
            if topic is not None:
                out[topic] = role
        return out


def describe_topics(topics: Mapping[str, TopicInfo], limit: int = 12) -> str:
    items = [f"{t.name} ({t.msgtype}, {t.count})" for t in sorted(topics.values(), key=lambda t: t.name)]
    if not items:
        return "no topics"
    more = f", ... and {len(items) - limit} more" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more


def _short(types: tuple[str, ...]) -> str:
    return " or ".join(t.rsplit("/", 1)[-1] for t in types)


def choose_topics(
    topics: Mapping[str, TopicInfo],
    explicit: Mapping[str, str | None] | None = None,
    profile: str = "generic",
    path: str | Path | None = None,
) -> TopicChoice:
    """Resolve every role (see the module docstring); raises :class:`TopicError` listing what is there."""
    if profile not in PROFILES:
        raise TopicError(f"unknown profile {profile!r}", field="--profile", hint=f"one of {', '.join(PROFILES)}")
    explicit = dict(explicit or {})
    chosen: dict[str, str | None] = {}
    for role in ROLES:
        wanted = ROLE_TYPES[role]
        flag = f"--{role}-topic"
        name = explicit.get(role)
        if name is not None and name.lower() == "none":
            if role in REQUIRED_ROLES:
                raise TopicError(f"the {role} topic is required", field=flag, path=path)
            chosen[role] = None
            continue
        if name is not None:
            if name not in topics:
                raise TopicError(f"no topic {name!r}; the bag has: {describe_topics(topics)}", path=path, field=flag)
            if topics[name].msgtype not in wanted:
                raise TopicError(
                    f"{name} is {topics[name].msgtype}, not a known {role} type ({_short(wanted)})",
                    path=path,
                    field=flag,
                    hint=f"pick a topic of type {_short(wanted)}",
                )
            chosen[role] = name
            continue
        from_profile = [n for n in PROFILES[profile].get(role, ()) if n in topics and topics[n].msgtype in wanted]
        if from_profile:
            chosen[role] = from_profile[0]
            continue
        candidates = sorted(t.name for t in topics.values() if t.msgtype in wanted and t.count != 0)
        if len(candidates) == 1:
            chosen[role] = candidates[0]
        elif len(candidates) > 1:
            listed = ", ".join(f"{c} ({topics[c].msgtype.rsplit('/', 1)[-1]}, {topics[c].count})" for c in candidates)
            raise TopicError(
                f"{len(candidates)} candidate {role} topics: {listed}",
                path=path,
                field=flag,
                hint=f"choose one with {flag}" + ("" if role in REQUIRED_ROLES else f" (or {flag} none)"),
            )
        elif role in REQUIRED_ROLES:
            raise TopicError(
                f"no {role} topic ({_short(wanted)}); the bag has: {describe_topics(topics)}",
                path=path,
                field=flag,
                hint=f"record one, or name it with {flag}",
            )
        else:
            chosen[role] = None
    types = {t: topics[t].msgtype for t in chosen.values() if t is not None}
    return TopicChoice(
        image=chosen["image"],  # type: ignore[arg-type]
        odom=chosen["odom"],  # type: ignore[arg-type]
        gps=chosen["gps"],
        cmd=chosen["cmd"],
        imu=chosen["imu"],
        types=types,
    )
