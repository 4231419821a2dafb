"""The one builder of every Zenoh key under upaa/<robot_id>/."""

from __future__ import annotations

from dataclasses import dataclass

SERVICES = ("robot", "controller", "supervisor", "estimator")
_FORBIDDEN = set("/*$#?@") | {" ", "\t", "\n", "\r"}
MAX_ID = 64


def check_name(what: str, name: str) -> str:
    """A robot id or service name must be one plain, non-empty key chunk."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"{what} must be a non-empty string, got {name!r}")
    bad = sorted(c for c in set(name) if c in _FORBIDDEN or not c.isprintable())
    if bad:
        raise ValueError(f"{what} {name!r} must not contain {bad[0]!r}")
    if len(name) > MAX_ID:
        raise ValueError(f"{what} {name!r} is longer than {MAX_ID} characters")
    return name


@dataclass(frozen=True, slots=True)
class Keys:
    """Keys(robot_id).state == "upaa/<robot_id>/robot/state", and so on."""

    robot_id: str

    def __post_init__(self) -> None:
        check_name("robot_id", self.robot_id)

    @property
    def prefix(self) -> str:
        return f"upaa/{self.robot_id}"

    def key(self, suffix: str) -> str:
        """prefix/suffix, for a relative key such as "robot/state"."""
        return f"{self.prefix}/{suffix}"

    @property
    def state(self) -> str:
        return self.key("robot/state")

    @property
    def speedj(self) -> str:
        return self.key("robot/speedj")

    @property
    def stop(self) -> str:
        return self.key("robot/stop")

    @property
    def truth(self) -> str:
        return self.key("robot/truth")

    @property
    def telemetry(self) -> str:
        return self.key("controller/telemetry")

    @property
    def p_plus(self) -> str:
        return self.key("estimator/p_plus")

    @property
    def limits(self) -> str:
        return self.key("supervisor/limits")

    @property
    def veto(self) -> str:
        return self.key("supervisor/veto")

    @property
    def kill(self) -> str:
        return self.key("supervisor/kill")

    @property
    def reset(self) -> str:
        return self.key("supervisor/reset")

    @property
    def tare(self) -> str:
        """The controller's queryable for `upaa tare` (the operator's)."""
        return self.key("controller/tare")

    def params(self, service: str) -> str:
        """The queryable listing a service's live parameters (`upaa param list|get`)."""
        return self.key(f"{check_name('service', service)}/params")

    def param_set(self, service: str) -> str:
        """The queryable changing one of a service's live parameters (`upaa param set`, the operator's)."""
        return self.key(f"{check_name('service', service)}/params/set")

    def param_change(self, service: str) -> str:
        """Where a service publishes each live parameter change it took (ParamChange), for the record."""
        return self.key(f"{check_name('service', service)}/param_change")

    def status(self, service: str) -> str:
        """The queryable answering with a Status message."""
        return self.key(f"{check_name('service', service)}/status")

    def alive(self, service: str) -> str:
        """The service's liveliness token."""
        return self.key(f"@alive/{check_name('service', service)}")

    @property
    def all(self) -> str:
        """Every data key of this robot (a `**` does not match the verbatim @alive chunk)."""
        return self.key("**")

    @property
    def all_status(self) -> str:
        return self.key("*/status")

    @property
    def all_params(self) -> str:
        return self.key("*/params")

    @property
    def all_alive(self) -> str:
        return self.key("@alive/*")

    def service_of_alive(self, key: str) -> str:
        """The service name from a liveliness key of this robot."""
        head = self.key("@alive/")
        if not key.startswith(head):
            raise ValueError(f"{key!r} is not a liveliness key of robot {self.robot_id!r}")
        return key[len(head) :]
