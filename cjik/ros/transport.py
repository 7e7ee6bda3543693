"""A DDS participant that speaks ROS 2 topics: thin publishers and subscribers over Cyclone DDS.

Usage (a JointState publisher and a TwistStamped subscriber on ROS_DOMAIN_ID 0, traffic
kept on this machine)::

    from cjik.ros import SENSOR_QOS, Participant, loopback_config
    from cjik.ros.messages import JointState, TwistStamped, to_time

    with Participant(0, loopback_config()) as dds:
        states = dds.publisher("/joint_states", JointState, SENSOR_QOS)
        commands = dds.subscriber("/cmd_twist", TwistStamped)
        states.write(JointState(name=["joint_1"], position=[0.1]))
        for twist in commands.take():  # non-blocking: what has arrived, maybe nothing
            ...

Topic names are ROS names (``/joint_states``), mapped to their DDS topics
(``rt/joint_states``) by :func:`cjik.ros.messages.topic_name`.
"""

from __future__ import annotations

import os
from typing import Any, Generic, TypeVar

from cjik.exceptions import InvalidInputError
from cjik.optional import require

require("cyclonedds", "ros", "cjik.ros")

from cyclonedds.core import Qos  # noqa: E402
from cyclonedds.domain import Domain, DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

from cjik.ros.messages import DEFAULT_QOS, topic_name  # noqa: E402

__all__ = ["Participant", "Publisher", "Subscriber", "domain_from_env", "loopback_config"]

M = TypeVar("M", bound=IdlStruct)


def loopback_config(address: str = "127.0.0.1") -> str:
    """A Cyclone DDS configuration that keeps all DDS traffic on one host address.

    It uses only the interface with ``address`` (loopback by default), turns multicast off
    and discovers peers by unicast to ``address`` alone (participant indices chosen
    automatically, so several processes on the host find each other). Data and discovery
    packets are then sent from and to ``address`` only. (Cyclone DDS still binds its
    unicast *receive* sockets to the wildcard address, as it always does; nothing is sent
    anywhere but ``address``.)
    """
    return (
        "<CycloneDDS><Domain><General>"
        f"<Interfaces><NetworkInterface address='{address}'/></Interfaces>"
        "<AllowMulticast>false</AllowMulticast>"
        "</General><Discovery>"
        f"<Peers><Peer address='{address}'/></Peers>"
        "<ParticipantIndex>auto</ParticipantIndex>"
        "</Discovery></Domain></CycloneDDS>"
    )


def domain_from_env(default: int = 0) -> int:
    """The ROS domain: ``ROS_DOMAIN_ID`` from the environment, else ``default``."""
    value = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not value:
        return default
    try:
        return _domain(int(value))
    except ValueError as exc:
        raise InvalidInputError(f"ROS_DOMAIN_ID must be an integer 0..232, got {value!r}") from exc


def _domain(domain: int) -> int:
    if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= 232:
        raise InvalidInputError(f"a DDS domain id is an integer 0..232, got {domain!r}")
    return domain


def _delete(entity: Any) -> None:
    """Delete a cyclonedds entity now rather than at garbage collection (idempotent)."""
    entity.__del__()


class Publisher(Generic[M]):
    """Writes one message type to one topic."""

    def __init__(self, writer: DataWriter, topic: str, message_type: type[M]) -> None:
        self._writer = writer
        self.topic = topic
        self.message_type = message_type

    def write(self, message: M) -> None:
        """Publish ``message`` (an instance of this publisher's message type)."""
        if not isinstance(message, self.message_type):
            raise InvalidInputError(
                f"{self.topic} carries {self.message_type.__name__}, got {type(message).__name__}"
            )
        self._writer.write(message)

    def matched(self) -> int:
        """How many subscribers (here or remote) currently match this publisher."""
        return len(self._writer.get_matched_subscriptions())

    def __repr__(self) -> str:
        return f"Publisher({self.topic!r}, {self.message_type.__name__})"


class Subscriber(Generic[M]):
    """Receives one message type from one topic; :meth:`take` never blocks."""

    def __init__(self, reader: DataReader, topic: str, message_type: type[M]) -> None:
        self._reader = reader
        self.topic = topic
        self.message_type = message_type

    def take(self, limit: int = 256) -> list[M]:
        """The messages that have arrived since the last take, oldest first (maybe none).

        At most ``limit``; the reader's QoS history (keep-last N) bounds how many wait.
        Disposal notices (a writer going away) are dropped: only data is returned.
        """
        samples = self._reader.take(N=limit)
        return [sample for sample in samples if isinstance(sample, self.message_type)]

    def matched(self) -> int:
        """How many publishers (here or remote) currently match this subscriber."""
        return len(self._reader.get_matched_publications())

    def __repr__(self) -> str:
        return f"Subscriber({self.topic!r}, {self.message_type.__name__})"


class Participant:
    """A DDS domain participant on ``domain`` with an explicit Cyclone DDS configuration.

    Args:
        domain: the DDS domain id, which ROS calls ROS_DOMAIN_ID (see
            :func:`domain_from_env`), 0..232.
        config: Cyclone DDS XML (e.g. :func:`loopback_config`), or None for Cyclone's
            defaults (which the ``CYCLONEDDS_URI`` environment variable may set). Cyclone
            holds one configuration per domain and process: a second Participant on the
            same domain in the same process must not be given one.

    A context manager; :meth:`close` deletes its DDS entities (also done when it is
    garbage collected).
    """

    def __init__(self, domain: int, config: str | None = None) -> None:
        self.domain_id = _domain(domain)
        self.config = config
        # the Domain entity carries the configuration; it must exist before the participant
        self._domain = Domain(self.domain_id, config) if config is not None else None
        self._participant = DomainParticipant(self.domain_id)
        self._topics: dict[str, Topic] = {}
        self._endpoints: list[Any] = []
        self._closed = False

    def _topic(self, topic: str, message_type: type[IdlStruct]) -> Topic:
        self._check_open()
        name = topic_name(topic)
        found = self._topics.get(name)
        if found is None:
            found = Topic(self._participant, name, message_type)
            self._topics[name] = found
        elif found.data_type is not message_type:
            raise InvalidInputError(
                f"topic {topic} already carries {found.data_type.__name__} in this participant, "
                f"not {message_type.__name__}"
            )
        return found

    def publisher(self, topic: str, message_type: type[M], qos: Qos = DEFAULT_QOS) -> Publisher[M]:
        """A publisher of ``message_type`` on the ROS topic ``topic`` (e.g. ``/joint_states``)."""
        writer = DataWriter(self._participant, self._topic(topic, message_type), qos=qos)
        self._endpoints.append(writer)
        return Publisher(writer, topic, message_type)

    def subscriber(
        self, topic: str, message_type: type[M], qos: Qos = DEFAULT_QOS
    ) -> Subscriber[M]:
        """A subscriber to ``message_type`` on the ROS topic ``topic``."""
        reader = DataReader(self._participant, self._topic(topic, message_type), qos=qos)
        self._endpoints.append(reader)
        return Subscriber(reader, topic, message_type)

    def _check_open(self) -> None:
        if self._closed:
            raise InvalidInputError("this Participant is closed")

    def close(self) -> None:
        """Delete the readers, writers, topics, the participant and its domain (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for entity in reversed(self._endpoints):
            _delete(entity)
        for entity in self._topics.values():
            _delete(entity)
        _delete(self._participant)
        if self._domain is not None:
            _delete(self._domain)
        self._endpoints.clear()
        self._topics.clear()

    def __enter__(self) -> Participant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"Participant(domain={self.domain_id}, {state})"
