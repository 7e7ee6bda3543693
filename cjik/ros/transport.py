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

**DDS Security** (authentication, access control, encryption, as SROS2 sets them up):
``loopback_config(security=Security.from_enclave(DIR))`` adds the ``<Security>`` element
with an SROS2 enclave's files. It needs a Cyclone DDS library that carries the security
plugins (``libdds_security_{auth,ac,crypto}``): the PyPI wheel of cyclonedds does not;
Debian's Cyclone DDS 0.10 with cyclonedds-python 0.10.5 built against it does
(``docs/ros-security.md``). cjik runs on cyclonedds 11 (the wheel) and on 0.10.5.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar
from xml.sax.saxutils import escape, quoteattr

from cjik.exceptions import InvalidInputError, did_you_mean
from cjik.optional import require

require("cyclonedds", "ros", "cjik.ros")

from cyclonedds import _clayer  # noqa: E402
from cyclonedds.core import DDSException, InstanceState, Qos, SampleState, ViewState  # noqa: E402
from cyclonedds.domain import Domain, DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

from cjik.ros.messages import DEFAULT_QOS, topic_name  # noqa: E402

__all__ = [
    "SECURITY_PLUGINS",
    "Participant",
    "Publisher",
    "Security",
    "Subscriber",
    "domain_from_env",
    "find_security_plugins",
    "loopback_config",
    "with_security",
]

M = TypeVar("M", bound=IdlStruct)


def loopback_config(address: str = "127.0.0.1", security: Security | None = None) -> str:
    """A Cyclone DDS configuration that keeps all DDS traffic on one host address.

    It uses only the interface with ``address`` (loopback by default), turns multicast off
    and discovers peers by unicast to ``address`` alone (participant indices chosen
    automatically, so several processes on the host find each other). Data and discovery
    packets are then sent from and to ``address`` only. (Cyclone DDS still binds its
    unicast *receive* sockets to the wildcard address, as it always does; nothing is sent
    anywhere but ``address``.)

    With ``security`` (:class:`Security`) the ``<Security>`` element is added: the
    participant then authenticates with its certificate, obeys the signed governance and
    permissions, and talks only to participants the governance admits.
    """
    a = quoteattr(address)
    return (
        "<CycloneDDS><Domain><General>"
        f"<Interfaces><NetworkInterface address={a}/></Interfaces>"
        "<AllowMulticast>false</AllowMulticast>"
        "</General><Discovery>"
        f"<Peers><Peer address={a}/></Peers>"
        "<ParticipantIndex>auto</ParticipantIndex>"
        "</Discovery>" + ("" if security is None else security.xml()) + "</Domain></CycloneDDS>"
    )


def with_security(config: str, security: Security) -> str:
    """A Cyclone DDS configuration (XML text) with ``security``'s ``<Security>`` added.

    Cyclone reads a list of configuration fragments separated by commas, later ones adding
    to the earlier ones, so the element goes in a fragment of its own after ``config``.
    """
    return f"{config.strip()},<CycloneDDS><Domain>{security.xml()}</Domain></CycloneDDS>"


SECURITY_PLUGINS = ("auth", "ac", "crypto")
"""The three DDS Security plugins, ``libdds_security_<name>.so``."""
_PLUGIN_FUNCTIONS = {
    "auth": ("init_authentication", "finalize_authentication"),
    "ac": ("init_access_control", "finalize_access_control"),
    "crypto": ("init_crypto", "finalize_crypto"),
}


def _loaded_libddsc() -> Path | None:
    """The Cyclone DDS C library (libddsc) this process's cyclonedds binding runs on."""
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                path = line.split()[-1]
                if Path(path).name.startswith("libddsc"):
                    return Path(path).resolve()
    except OSError:  # pragma: no cover - not Linux
        pass
    from cyclonedds.internal import DDS

    name = getattr(DDS._dll_handle, "_name", "")
    return Path(name).resolve() if os.path.isabs(name) else None


def find_security_plugins() -> Path | None:
    """The directory of the DDS Security plugins that go with this process's libddsc.

    Looked for beside the libddsc the cyclonedds binding loaded (a source build, ROS's
    install) and in its ``libddsc0debian/`` subdirectory (Debian's package); None when they
    are not there (the PyPI wheel of cyclonedds: it has no plugins). Plugins of another
    Cyclone DDS build must not be used: they link their own libddsc.
    """
    lib = _loaded_libddsc()
    if lib is None:
        return None
    for folder in (lib.parent, lib.parent / "libddsc0debian"):
        if all((folder / f"libdds_security_{p}.so").is_file() for p in SECURITY_PLUGINS):
            return folder
    return None


#: an SROS2 enclave's files, by Security field
ENCLAVE_FILES = {
    "identity_certificate": "cert.pem",
    "private_key": "key.pem",
    "identity_ca": "identity_ca.cert.pem",
    "permissions_ca": "permissions_ca.cert.pem",
    "governance": "governance.p7s",
    "permissions": "permissions.p7s",
}


@dataclass(frozen=True)
class Security:
    """The files of one DDS Security identity, as an SROS2 enclave holds them.

    Attributes:
        identity_certificate: this participant's X.509 certificate (PEM), signed by the
            identity CA (SROS2: ``cert.pem``).
        private_key: its private key (PEM; SROS2: ``key.pem``).
        identity_ca: the CA certificate that authenticates participants
            (``identity_ca.cert.pem``).
        permissions_ca: the CA certificate that signs governance and permissions
            (``permissions_ca.cert.pem``).
        governance: the domain's governance document, S/MIME signed by the permissions CA
            (``governance.p7s``).
        permissions: this identity's permissions document, signed likewise
            (``permissions.p7s``).
        plugins: the directory of ``libdds_security_{auth,ac,crypto}.so``; None: the one
            :func:`find_security_plugins` finds for the running Cyclone DDS.

    Paths are made absolute; every file must exist.
    """

    identity_certificate: Path
    private_key: Path
    identity_ca: Path
    permissions_ca: Path
    governance: Path
    permissions: Path
    plugins: Path | None = None

    def __post_init__(self) -> None:
        for name in ENCLAVE_FILES:
            value = getattr(self, name)
            if not isinstance(value, (str, os.PathLike)) or not str(value):
                raise InvalidInputError(f"security {name} must be a file path, got {value!r}")
            path = Path(value).expanduser().absolute()
            if not path.is_file():
                raise InvalidInputError(f"security {name}: no such file {path}")
            object.__setattr__(self, name, path)
        if self.plugins is not None:
            folder = Path(self.plugins).expanduser().absolute()
            missing = [p for p in SECURITY_PLUGINS if not (folder / _plugin(p)).is_file()]
            if missing:
                names = ", ".join(_plugin(p) for p in missing)
                raise InvalidInputError(f"security plugins: {folder} lacks {names}")
            object.__setattr__(self, "plugins", folder)

    @classmethod
    def from_enclave(
        cls, enclave: str | os.PathLike, plugins: str | os.PathLike | None = None
    ) -> Security:
        """The identity of an SROS2 enclave directory (``<keystore>/enclaves/<name>``, with
        ``cert.pem``, ``key.pem``, ``identity_ca.cert.pem``, ``permissions_ca.cert.pem``,
        ``governance.p7s``, ``permissions.p7s``)."""
        folder = Path(enclave).expanduser().absolute()
        if not folder.is_dir():
            raise InvalidInputError(f"security enclave: no such directory {folder}")
        missing = [f for f in ENCLAVE_FILES.values() if not (folder / f).is_file()]
        if missing:
            raise InvalidInputError(
                f"security enclave {folder} lacks {', '.join(missing)} (an SROS2 enclave has "
                f"{', '.join(ENCLAVE_FILES.values())})"
            )
        files = {name: folder / f for name, f in ENCLAVE_FILES.items()}
        return cls(**files, plugins=None if plugins is None else Path(plugins))

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], base: str | os.PathLike = ".") -> Security:
        """From a TOML table: ``enclave = DIR`` or the six files by field name, and optionally
        ``plugins = DIR``; relative paths are relative to ``base``."""
        if not isinstance(table, Mapping):
            raise InvalidInputError(f"security must be a table, got {table!r}")
        known = ["enclave", *ENCLAVE_FILES, "plugins"]
        for key, value in table.items():
            if key not in known:
                raise InvalidInputError(
                    f"unknown key security.{key}{did_you_mean(key, known)}; valid: "
                    f"{', '.join(known)}"
                )
            if not isinstance(value, str) or not value:
                raise InvalidInputError(f"security.{key} must be a path, got {value!r}")
        paths = {k: Path(base) / Path(v).expanduser() for k, v in table.items()}
        plugins = paths.pop("plugins", None)
        if "enclave" in paths:
            if len(paths) > 1:
                extra = ", ".join(k for k in paths if k != "enclave")
                raise InvalidInputError(f"security: give enclave or the files, not both ({extra})")
            return cls.from_enclave(paths["enclave"], plugins)
        missing = [k for k in ENCLAVE_FILES if k not in paths]
        if missing:
            raise InvalidInputError(
                f"security needs enclave = DIR or all of {', '.join(ENCLAVE_FILES)}; "
                f"missing {', '.join(missing)}"
            )
        return cls(**paths, plugins=plugins)

    def plugin_folder(self) -> Path:
        """:attr:`plugins`, or the one found for the running Cyclone DDS (InvalidInputError:
        none)."""
        if self.plugins is not None:
            return self.plugins
        found = find_security_plugins()
        if found is None:
            lib = _loaded_libddsc()
            raise InvalidInputError(
                f"DDS Security: the Cyclone DDS library this cyclonedds binding runs on "
                f"({lib or 'unknown'}) has no security plugins (libdds_security_auth.so, "
                "_ac.so, _crypto.so) beside it; the PyPI wheel of cyclonedds lacks them (see "
                "docs/ros-security.md: Debian's Cyclone DDS 0.10 with cyclonedds 0.10.5)"
            )
        return found

    def xml(self) -> str:
        """The ``<Security>`` element of a Cyclone DDS configuration (under ``<Domain>``)."""
        folder = self.plugin_folder()

        def library(plugin: str) -> str:
            init, finalize = _PLUGIN_FUNCTIONS[plugin]
            path = quoteattr(str(folder / _plugin(plugin)))
            return (
                f"<Library path={path} initFunction={quoteattr(init)} "
                f"finalizeFunction={quoteattr(finalize)}/>"
            )

        def uri(path: Path) -> str:
            return escape(f"file:{path}")

        return (
            f"<Security><Authentication>{library('auth')}"
            f"<IdentityCertificate>{uri(self.identity_certificate)}</IdentityCertificate>"
            f"<IdentityCA>{uri(self.identity_ca)}</IdentityCA>"
            f"<PrivateKey>{uri(self.private_key)}</PrivateKey>"
            f"</Authentication><AccessControl>{library('ac')}"
            f"<PermissionsCA>{uri(self.permissions_ca)}</PermissionsCA>"
            f"<Governance>{uri(self.governance)}</Governance>"
            f"<Permissions>{uri(self.permissions)}</Permissions>"
            f"</AccessControl><Cryptographic>{library('crypto')}</Cryptographic></Security>"
        )


def _plugin(name: str) -> str:
    return f"libdds_security_{name}.so"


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


def _matched(endpoint: DataWriter | DataReader) -> int:
    """How many remote endpoints match a writer or reader.

    cyclonedds 11 lists them (``get_matched_subscriptions`` / ``get_matched_publications``);
    0.10 has neither, so there the C library's matched status is asked (``current_count``).
    """
    if isinstance(endpoint, DataWriter):
        listing = getattr(endpoint, "get_matched_subscriptions", None)
        status_type, function = "publication_matched_status", "dds_get_publication_matched_status"
    else:
        listing = getattr(endpoint, "get_matched_publications", None)
        status_type, function = "subscription_matched_status", "dds_get_subscription_matched_status"
    if listing is not None:
        return len(listing())
    import ctypes

    from cyclonedds.internal import DDS, dds_c_t

    status = getattr(dds_c_t, status_type)()
    call = DDS._dll_handle[function]  # [] gives a function object of our own (no shared argtypes)
    call.argtypes = [dds_c_t.entity, ctypes.POINTER(type(status))]
    call.restype = dds_c_t.returnv
    rc = call(endpoint._ref, ctypes.byref(status))
    if rc != 0:
        raise InvalidInputError(f"{function} failed (DDS return code {rc})")
    return int(status.current_count)


@contextmanager
def _permission(topic: str, action: str) -> Iterator[None]:
    """DDS Security's refusal to create an endpoint as a one-line error naming the topic."""
    try:
        yield
    except DDSException as exc:
        if "NOT_ALLOWED_BY_SECURITY" not in str(exc):
            raise
        raise InvalidInputError(
            f"DDS Security: this participant's permissions do not let it {action} "
            f"{'to' if action == 'subscribe' else 'on'} {topic} (DDS topic {topic_name(topic)})"
        ) from None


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

    def write_cdr(self, data: bytes) -> None:
        """Publish a message already encoded as CDR (its encapsulation header first, its
        length a multiple of 4: :mod:`cjik.ros.cdr`), skipping cyclonedds' serialiser."""
        ret = _clayer.ddspy_write(self._writer._ref, data)
        if ret < 0:
            raise DDSException(ret, f"Occurred while writing a sample on {self.topic}")

    def matched(self) -> int:
        """How many subscribers (here or remote) currently match this publisher."""
        return _matched(self._writer)

    def __repr__(self) -> str:
        return f"Publisher({self.topic!r}, {self.message_type.__name__})"


_ANY = SampleState.Any | ViewState.Any | InstanceState.Any


class _CTake:
    """cyclonedds' C-layer take: ``ddspy_take(reader, mask, N)`` in cyclonedds 11,
    ``ddspy_take(reader, N)`` in 0.10 (which one is found at the first call)."""

    masked: bool | None = None

    @classmethod
    def take(cls, reader: DataReader, limit: int) -> Any:
        """[(bytes, SampleInfo)] or an error code."""
        if cls.masked is None:
            try:
                ret = _clayer.ddspy_take(reader._ref, _ANY, limit)
            except TypeError:
                cls.masked = False
            else:
                cls.masked = True
                return ret
        if cls.masked:
            return _clayer.ddspy_take(reader._ref, _ANY, limit)
        return _clayer.ddspy_take(reader._ref, limit)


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

    def take_cdr(self, limit: int = 256) -> list[bytes]:
        """The serialised messages (CDR, encapsulation header first) that have arrived since
        the last take, oldest first, undecoded (:mod:`cjik.ros.cdr`); disposal notices
        dropped."""
        ret = _CTake.take(self._reader, limit)
        if isinstance(ret, int):
            raise DDSException(ret, f"Occurred while taking data on {self.topic}")
        return [data for data, info in ret if info.valid_data]

    def matched(self) -> int:
        """How many publishers (here or remote) currently match this subscriber."""
        return _matched(self._reader)

    def __repr__(self) -> str:
        return f"Subscriber({self.topic!r}, {self.message_type.__name__})"


#: a recorder's hook (:meth:`cjik.ros.bag.Recorder.tap`): tap(data, log_time, publish_time)
_Tap = Callable[[bytes, int, int], None]


class _RecordedPublisher(Publisher[M]):
    """A Publisher whose every message also goes to a recorder (:meth:`Participant.record`):
    :meth:`write` serialises the message once (as cyclonedds would) and sends those bytes."""

    def __init__(
        self, writer: DataWriter, topic: str, message_type: type[M], recorder: Any
    ) -> None:
        super().__init__(writer, topic, message_type)
        self.tap: _Tap = recorder.tap(topic, message_type)

    def write(self, message: M) -> None:
        if not isinstance(message, self.message_type):
            raise InvalidInputError(
                f"{self.topic} carries {self.message_type.__name__}, got {type(message).__name__}"
            )
        data = message.serialize(use_version_2=getattr(self._writer, "_use_version_2", None))
        self.write_cdr(data + b"\0" * (-len(data) % 4))  # padded as DataWriter.write pads

    def write_cdr(self, data: bytes) -> None:
        super().write_cdr(data)
        now = time.time_ns()
        self.tap(data, now, now)


class _RecordedSubscriber(Subscriber[M]):
    """A Subscriber whose every message taken also goes to a recorder
    (:meth:`Participant.record`): the bytes as received, stamped with the time taken."""

    def __init__(
        self, reader: DataReader, topic: str, message_type: type[M], recorder: Any
    ) -> None:
        super().__init__(reader, topic, message_type)
        self.tap: _Tap = recorder.tap(topic, message_type)

    def take(self, limit: int = 256) -> list[M]:
        return [self.message_type.deserialize(data) for data in self.take_cdr(limit)]

    def take_cdr(self, limit: int = 256) -> list[bytes]:
        got = super().take_cdr(limit)
        if got:
            now = time.time_ns()
            for data in got:
                self.tap(data, now, now)
        return got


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
        self._domain: Domain | None = None
        try:
            if config is not None:
                self._domain = Domain(self.domain_id, config)
            self._participant = DomainParticipant(self.domain_id)
        except DDSException as exc:
            if self._domain is not None:
                _delete(self._domain)
            if config is None or "<Security>" not in config:
                raise
            raise InvalidInputError(
                f"DDS Security: the participant could not be created ({exc}); Cyclone DDS "
                "prints why on stderr (a key that is not the certificate's, a certificate "
                "the identity CA did not sign, a governance or permissions document the "
                "permissions CA did not sign or cannot parse, a permissions subject that is "
                "not the certificate's)"
            ) from None
        self._topics: dict[str, Topic] = {}
        self._endpoints: list[Any] = []
        self._closed = False
        self._recorder: Any = None  # (record(): cjik.ros.bag.Recorder)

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
        with _permission(topic, "publish"):
            writer = DataWriter(self._participant, self._topic(topic, message_type), qos=qos)
        self._endpoints.append(writer)
        if self._recorder is not None:
            return _RecordedPublisher(writer, topic, message_type, self._recorder)
        return Publisher(writer, topic, message_type)

    def subscriber(
        self, topic: str, message_type: type[M], qos: Qos = DEFAULT_QOS
    ) -> Subscriber[M]:
        """A subscriber to ``message_type`` on the ROS topic ``topic``."""
        with _permission(topic, "subscribe"):
            reader = DataReader(self._participant, self._topic(topic, message_type), qos=qos)
        self._endpoints.append(reader)
        if self._recorder is not None:
            return _RecordedSubscriber(reader, topic, message_type, self._recorder)
        return Subscriber(reader, topic, message_type)

    def record(self, recorder: Any) -> None:
        """Hand every message of the publishers and subscribers made from now on to
        ``recorder`` (a :class:`cjik.ros.bag.Recorder`; None: stop for new ones): the CDR
        bytes each writes or takes, with the time [ns], one append each (no second
        serialisation: what is written is serialised once and sent as those bytes)."""
        self._recorder = recorder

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
