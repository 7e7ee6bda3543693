"""The ROS 2 layer over DDS: ROS messages and topics without a ROS installation.

ROS 2 (with ``rmw_cyclonedds``) is DDS underneath: a ROS topic ``/<name>`` is the DDS
topic ``rt/<name>``, the message ``pkg/msg/Type`` is the DDS type
``pkg::msg::dds_::Type_`` in plain CDR, and the domain is ``ROS_DOMAIN_ID``. This package
speaks that directly through the Eclipse Cyclone DDS Python binding, so a cjik process
and ROS 2 nodes exchange messages with no ROS package on cjik's side.

- :mod:`cjik.ros.messages`: the ROS message types cjik uses, as IDL dataclasses, the
  time conversions, ROS topic names and the ROS QoS presets.
- :mod:`cjik.ros.transport`: :class:`Participant`, a DDS participant with an explicit
  Cyclone DDS configuration (:func:`loopback_config` keeps traffic on 127.0.0.1), and its
  thin publishers and subscribers.

Needs the ``[ros]`` extra (``pip install "cjik[ros]"``, the ``cyclonedds`` package).
"""

from cjik.optional import require

require("cyclonedds", "ros", "cjik.ros")

from cjik.ros.messages import (  # noqa: E402
    DEFAULT_QOS,
    SENSOR_QOS,
    from_duration,
    from_time,
    to_duration,
    to_time,
    topic_name,
)
from cjik.ros.transport import Participant, Publisher, Subscriber, loopback_config  # noqa: E402

__all__ = [
    "DEFAULT_QOS",
    "SENSOR_QOS",
    "Participant",
    "Publisher",
    "Subscriber",
    "from_duration",
    "from_time",
    "loopback_config",
    "to_duration",
    "to_time",
    "topic_name",
]
