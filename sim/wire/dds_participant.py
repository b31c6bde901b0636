"""Joining PX4's DDS: the QoS of PX4's uXRCE-DDS client and of ROS 2, and participants.

QoS, as PX4's client creates its entities (``utilities.hpp``) and the ROS 2 examples use:

- ``/fmu/out`` (PX4 writes): best effort, transient local, keep last; a reader on the
  companion uses the ROS 2 sensor-data profile (best effort, volatile, keep last 5), as
  PX4's documentation asks.
- ``/fmu/in`` (PX4 reads): PX4's reader is best effort, volatile, keep last; the companion
  writes with the ROS 2 default (reliable, volatile, keep last 10), which matches it.
"""

from __future__ import annotations

import os

from cyclonedds.core import DDSException, Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.util import duration

from quadpayload.firmware_params import QuadPayloadError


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
