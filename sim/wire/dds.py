"""PX4's uXRCE-DDS interface: px4_msgs types, ROS 2 topic names and QoS, shared by both sides.

PX4's uXRCE-DDS client (``uxrce_dds_client`` on the flight controller, bridged to DDS by a
MicroXRCEAgent on the companion) publishes and subscribes the uORB topics listed in
PX4-Autopilot's ``src/modules/uxrce_dds_client/dds_topics.yaml``. On DDS they appear as ROS 2
topics: ``/fmu/out/vehicle_status`` is the DDS topic ``rt/fmu/out/vehicle_status`` of type
``px4_msgs::msg::dds_::VehicleStatus_``. From PX4 v1.16 on, the topic of a message whose
``MESSAGE_VERSION`` is not 0 carries the version: ``rt/fmu/out/vehicle_status_v1``.

The structs (:mod:`quadpayload.sim.wire.px4_msgs`) are PX4/px4_msgs's ``.msg`` files of the
release tags v1.15.4 and v1.16.2, field for field in their order, with their units in the
comments; constants are class attributes (not fields). Only VehicleStatus and
VehicleLocalPosition differ between the two releases among the messages used here (see
:data:`RELEASES`). They are plain
:class:`cyclonedds.idl.IdlStruct` classes: Cyclone DDS serializes them as XCDR1, final
extensibility, as ROS 2's rosidl-generated types are.

QoS, as PX4's client creates its entities (``utilities.hpp``) and the ROS 2 examples use:

- ``/fmu/out`` (PX4 writes): best effort, transient local, keep last; a reader on the
  companion uses the ROS 2 sensor-data profile (best effort, volatile, keep last 5), as
  PX4's documentation asks.
- ``/fmu/in`` (PX4 reads): PX4's reader is best effort, volatile, keep last; the companion
  writes with the ROS 2 default (reliable, volatile, keep last 10), which matches it.

Frames are PX4's: NED world, FRD body, Hamilton quaternions (w, x, y, z) from body to world.
"""

# No "from __future__ import annotations": cyclonedds resolves the field types at class creation.

import enum
import os
from dataclasses import dataclass

from cyclonedds.core import DDSException, Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.util import duration

from quadpayload.firmware_params import QuadPayloadError
from quadpayload.sim.wire.px4_msgs import (  # noqa: F401 - the types are part of this interface
    ActuatorMotors,
    EscReport,
    EscStatus,
    OffboardControlMode,
    SensorCombined,
    VehicleAttitude,
    VehicleCommand,
    VehicleCommandAck,
    VehicleLocalPosition,
    VehicleLocalPositionV115,
    VehicleOdometry,
    VehicleStatus,
    VehicleStatusV115,
    VehicleThrustSetpoint,
    VehicleTorqueSetpoint,
)


# ============================================================================ topics
class Direction(enum.Enum):
    """Seen from PX4: ``in`` topics PX4 reads, ``out`` topics PX4 writes."""

    IN = "in"
    OUT = "out"


@dataclass(frozen=True)
class TopicSpec:
    """One uXRCE-DDS topic: its uORB name, direction and type per release."""

    name: str
    direction: Direction
    type_v115: type
    type_v116: type

    @property
    def message_version(self) -> int:
        return int(getattr(self.type_v116, "MESSAGE_VERSION", 0))


#: The topics used here, as PX4's dds_topics.yaml lists them (esc_status is not in PX4's
#: default list: a firmware built with it added publishes it).
TOPICS: dict[str, TopicSpec] = {
    s.name: s
    for s in (
        TopicSpec("offboard_control_mode", Direction.IN, OffboardControlMode, OffboardControlMode),
        TopicSpec("actuator_motors", Direction.IN, ActuatorMotors, ActuatorMotors),
        TopicSpec(
            "vehicle_thrust_setpoint", Direction.IN, VehicleThrustSetpoint, VehicleThrustSetpoint
        ),  # fmt: skip
        TopicSpec(
            "vehicle_torque_setpoint", Direction.IN, VehicleTorqueSetpoint, VehicleTorqueSetpoint
        ),  # fmt: skip
        TopicSpec("vehicle_command", Direction.IN, VehicleCommand, VehicleCommand),
        TopicSpec("vehicle_command_ack", Direction.OUT, VehicleCommandAck, VehicleCommandAck),
        TopicSpec("vehicle_odometry", Direction.OUT, VehicleOdometry, VehicleOdometry),
        TopicSpec("vehicle_status", Direction.OUT, VehicleStatusV115, VehicleStatus),
        TopicSpec(
            "vehicle_local_position", Direction.OUT, VehicleLocalPositionV115, VehicleLocalPosition
        ),  # fmt: skip
        TopicSpec("vehicle_attitude", Direction.OUT, VehicleAttitude, VehicleAttitude),
        TopicSpec("sensor_combined", Direction.OUT, SensorCombined, SensorCombined),
        TopicSpec("esc_status", Direction.OUT, EscStatus, EscStatus),
    )
}

#: PX4 releases whose message definitions are declared here.
RELEASES = ("1.15", "1.16")
DEFAULT_RELEASE = "1.15"


def topic_type(name: str, release: str = DEFAULT_RELEASE) -> type:
    """The struct of topic ``name`` in PX4 ``release`` (``1.15`` or ``1.16``)."""
    _check_release(release)
    spec = TOPICS[name]
    return spec.type_v115 if release == "1.15" else spec.type_v116


def topic_name(name: str, release: str = DEFAULT_RELEASE, namespace: str = "") -> str:
    """The DDS topic name, e.g. ``rt/fmu/out/vehicle_status_v1`` (v1.16) for
    ``vehicle_status``; ``namespace`` is PX4's UXRCE_DDS_NS (``rt/<ns>/fmu/...``)."""
    _check_release(release)
    spec = TOPICS[name]
    suffix = f"_v{spec.message_version}" if release != "1.15" and spec.message_version else ""
    ns = f"{namespace.strip('/')}/" if namespace.strip("/") else ""
    return f"rt/{ns}fmu/{spec.direction.value}/{name}{suffix}"


def _check_release(release: str) -> None:
    if release not in RELEASES:
        raise ValueError(f"PX4 release {release!r} not declared; use one of {RELEASES}")


def px4_writer_qos() -> Qos:
    """QoS of PX4's own writers (/fmu/out): best effort, transient local, keep last 1."""
    return Qos(
        Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal,
        Policy.History.KeepLast(1),
    )


def px4_reader_qos(depth: int = 8) -> Qos:
    """QoS of PX4's readers (/fmu/in): best effort, volatile, keep last ``depth``."""
    return Qos(
        Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(depth)
    )


def companion_reader_qos() -> Qos:
    """The ROS 2 sensor-data profile PX4 asks /fmu/out subscribers to use."""
    return Qos(
        Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(5)
    )


def companion_writer_qos() -> Qos:
    """The ROS 2 default publisher profile (PX4's offboard example): reliable, keep last 10."""
    return Qos(
        Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
        Policy.Durability.Volatile,
        Policy.History.KeepLast(10),
    )


# ======================================================================= participants
#: Cyclone DDS configuration for loopback only: the loopback interface, no multicast,
#: unicast discovery of the participants on this machine.
_LOOPBACK_CONFIG = """<CycloneDDS><Domain Id="{domain}"><General>
<Interfaces><NetworkInterface name="lo"/></Interfaces><AllowMulticast>false</AllowMulticast>
</General><Discovery><ParticipantIndex>auto</ParticipantIndex>
<MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>
<Peers><Peer address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>"""

_domains: dict[int, Domain] = {}


class DdsError(QuadPayloadError, RuntimeError):
    """DDS could not be set up (bad domain id, no interface, Cyclone DDS error)."""


def open_participant(domain_id: int = 0, loopback: bool | None = None) -> DomainParticipant:
    """A DomainParticipant on ``domain_id`` (PX4's UXRCE_DDS_DOM_ID, ROS_DOMAIN_ID).

    Parameters
    ----------
    domain_id
        DDS domain, 0 .. 232.
    loopback
        Restrict DDS to the loopback interface with unicast discovery (tests, a vehicle and
        a bridge on one machine). Default: True unless ``CYCLONEDDS_URI`` configures
        Cyclone DDS (then that configuration is used as it is, e.g. to reach a
        MicroXRCEAgent on another host).

    Raises
    ------
    DdsError
        For a domain id out of range or a Cyclone DDS failure.
    """
    if not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise DdsError(f"DDS domain id must be an integer within 0 .. 232, got {domain_id!r}")
    if loopback is None:
        loopback = not os.environ.get("CYCLONEDDS_URI")
    try:
        if loopback and domain_id not in _domains:
            _domains[domain_id] = Domain(domain_id, _LOOPBACK_CONFIG.format(domain=domain_id))
        return DomainParticipant(domain_id)
    except DDSException as exc:
        raise DdsError(f"cannot open DDS domain {domain_id}: {exc}") from None
