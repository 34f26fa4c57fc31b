"""Cyclone DDS set-up for the G1: a participant on one network interface, readers that note when each sample
arrived, and the Cyclone XML configurations (the robot's interface, or a loopback-only one for tests).

Why Cyclone DDS 0.10.2 (C library) with the ``cyclonedds`` 0.10.2 Python binding: it is what Unitree's SDKs
pin (``unitree_sdk2_python``'s ``setup.py``: ``cyclonedds==0.10.2``; ``unitree_sdk2`` ships Cyclone 0.10.2),
so it is what the robot's own processes speak. A cyclonedds 11 participant peered with a Cyclone 0.10.2 one
crashed the 0.10.2 side (a NULL dereference in its type-lookup reply handling), so a newer binding could take
down processes on the robot. ``far-unitree-sdk`` (Unitree's C++ SDK on Cyclone 0.10.2) hides what the
safety checks need (``tick``, the state's CRC, when a state arrived) and fixes the domain at 0.

The 0.10.2 binding has no wheel for Python >= 3.11: it is built from its sdist against an installed Cyclone
0.10.2 (``CYCLONEDDS_HOME``; Debian 12 ships it as ``cyclonedds-dev``); see the README's "On a real G1".
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from xml.sax.saxutils import quoteattr

from cyclonedds._clayer import ddspy_take, ddspy_write
from cyclonedds.core import Listener
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

__all__ = [
    "LOWSTATE_TOPIC",
    "LOWCMD_TOPIC",
    "MAP_TOPIC",
    "ROBOT_DOMAIN",
    "interface_config",
    "loopback_config",
    "DdsNode",
    "Latest",
    "take_raw",
    "write_raw",
]

LOWSTATE_TOPIC = "rt/lowstate"
LOWCMD_TOPIC = "rt/lowcmd"
MAP_TOPIC = "glad/height_map"
#: The domain Unitree's robots use (``ChannelFactoryInitialize(0, ...)`` in every Unitree example).
ROBOT_DOMAIN = 0


def interface_config(interface: str) -> str:
    """The Cyclone XML Unitree's Python SDK uses (``ChannelConfigHasInterface``): one named interface."""
    return (
        '<CycloneDDS><Domain Id="any"><General><Interfaces>'
        f'<NetworkInterface name={quoteattr(interface)} priority="default" multicast="default"/>'
        "</Interfaces></General></Domain></CycloneDDS>"
    )


def loopback_config(max_participants: int = 8) -> str:
    """Cyclone XML for talking to this machine only: interface ``lo``, multicast off, unicast discovery to
    127.0.0.1 for up to ``max_participants`` participants (one port each)."""
    return (
        '<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="lo"/></Interfaces>'
        "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto"
        f"</ParticipantIndex><MaxAutoParticipantIndex>{max_participants}</MaxAutoParticipantIndex>"
        '<Peers><Peer address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>'
    )


class Latest:
    """The newest sample of a topic and the local time (s, ``time.monotonic``) it arrived; thread-safe."""

    def __init__(self):
        self._lock = threading.Lock()
        self.sample, self.received_s, self.count = None, None, 0

    def put(self, sample, received_s: float) -> None:
        with self._lock:
            self.sample, self.received_s, self.count = sample, received_s, self.count + 1

    def get(self) -> tuple[object, float | None]:
        with self._lock:
            return self.sample, self.received_s


def take_raw(reader, n: int = 64) -> list[bytes]:
    """Up to ``n`` serialized samples (valid data only) taken from a ``cyclonedds`` DataReader, through the
    binding's C layer (``cyclonedds._clayer``, what ``DataReader.take`` calls before deserializing)."""
    got = ddspy_take(reader._ref, n)
    if isinstance(got, int):
        raise RuntimeError(f"DDS take failed with code {got}")
    return [data for data, info in got if info.valid_data]


def write_raw(writer: DataWriter, data: bytes) -> None:
    """Write a serialized sample (:mod:`glad_rl.deploy.cdr`) with a ``cyclonedds`` DataWriter."""
    ret = ddspy_write(writer._ref, data)
    if ret < 0:
        raise RuntimeError(f"DDS write failed with code {ret}")


class DdsNode:
    """One DDS participant in ``domain_id`` configured by ``config`` (XML), with one writer and at most one
    reader per topic until :meth:`close` (a context manager: closed on exit); no deletion before then
    races a listener callback.

    Default QoS on both ends, as Unitree's SDK channels use (reliable writers, best-effort readers). Every
    :meth:`subscribe` callback of a topic sees each sample its reader takes; :meth:`unsubscribe` stops one.
    """

    def __init__(self, domain_id: int, config: str):
        self.domain = Domain(domain_id, config)
        self.participant = DomainParticipant(domain_id)
        self._topics: dict[str, Topic] = {}
        self._writers: dict[str, DataWriter] = {}
        self._readers: dict[str, tuple[DataReader, bool]] = {}
        self._callbacks: dict[str, list[Callable[[object, float], None]]] = {}
        self._lock = threading.Lock()

    def _topic(self, name: str, msg_type) -> Topic:
        if name not in self._topics:
            self._topics[name] = Topic(self.participant, name, msg_type)
        return self._topics[name]

    def writer(self, name: str, msg_type) -> DataWriter:
        """The node's writer of topic ``name``."""
        if name not in self._writers:
            self._writers[name] = DataWriter(self.participant, self._topic(name, msg_type))
        return self._writers[name]

    def subscribe(
        self, name: str, msg_type, on_sample: Callable[[object, float], None], raw: bool = False
    ) -> Callable[[object, float], None]:
        """Call ``on_sample(sample, arrival_s)`` (``time.monotonic``) on Cyclone's thread for every sample of
        topic ``name`` (with ``raw``, its serialized bytes: see :mod:`glad_rl.deploy.cdr`); returns the
        handle for :meth:`unsubscribe`. ValueError when the topic is already read the other way."""
        with self._lock:
            if name in self._readers and self._readers[name][1] != raw:
                raise ValueError(f"topic {name!r} is already read with raw={not raw}")
            self._callbacks.setdefault(name, []).append(on_sample)
            if name in self._readers:
                return on_sample

        def on_data_available(reader):
            if reader is None:  # the reader is being deleted
                return
            now = time.monotonic()
            samples = take_raw(reader) if raw else reader.take(N=64)
            with self._lock:
                callbacks = list(self._callbacks.get(name, ()))
            for sample in samples:
                for callback in callbacks:
                    callback(sample, now)

        reader = DataReader(
            self.participant,
            self._topic(name, msg_type),
            listener=Listener(on_data_available=on_data_available),
        )
        with self._lock:
            self._readers[name] = (reader, raw)
        return on_sample

    def unsubscribe(self, name: str, handle) -> None:
        """Stop calling ``handle`` (from :meth:`subscribe`) for topic ``name``."""
        with self._lock:
            callbacks = self._callbacks.get(name, [])
            if handle in callbacks:
                callbacks.remove(handle)

    def close(self) -> None:
        """Delete the node's entities now: readers, writers, topics, the participant, then its domain (so a
        new node may configure the domain again); idempotent.

        Left to the garbage collector, a reader's listener (a ctypes callback in a reference cycle with this
        node) can be freed before its reader is deleted, and the next sample or status Cyclone's thread
        delivers jumps into freed memory: a segfault of the process seconds later, anywhere (seen in the
        test suite). Cyclone's ``dds_delete`` waits for a callback in progress, so deleting in this order
        first leaves nothing to call. The binding has no public delete: each entity's own finaliser
        (``Entity.__del__``, which deletes it once and makes a later call a no-op) is called here, which is
        sound only because ``cyclonedds`` is pinned exactly."""
        with self._lock:
            self._callbacks.clear()
            entities = [reader for reader, _ in self._readers.values()]
            entities += [*self._writers.values(), *self._topics.values()]
            self._readers, self._writers, self._topics = {}, {}, {}
            participant, self.participant = self.participant, None
        if participant is None:
            return
        for entity in (*entities, participant, self.domain):  # outside the lock: a callback may take it
            entity.__del__()

    def __enter__(self) -> DdsNode:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
