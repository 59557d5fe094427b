"""The output-encoder protocol and its registry: what the server's destinations read.

An output protocol is one :class:`OutputEncoder` subclass — a ``name`` (the ``kind`` of an
``[[outputs]]`` table), a schedule (``scheduler``, a :class:`~redins.outputs.RateScheduler`
over the protocol's messages, read ahead by :meth:`OutputEncoder.due_by`) and
:meth:`OutputEncoder.encode` turning one :class:`~redins.outputs.NavEpoch` into the
datagrams due at it — registered with :func:`register_encoder`. The server builds one
encoder per destination from its configuration (:meth:`OutputEncoder.from_config`) and
sends what ``encode`` returns; it knows no protocol by name. An unknown kind is refused
(:func:`encoder_class`), never treated as another protocol.

The built-in kinds are registered by module path and imported on first use, so that the
registry (and the validation of a configuration) does not import pymavlink, an optional
extra, until a MAVLink destination is made.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from typing import Any, ClassVar

from redins.core.errors import ConfigError
from redins.outputs import NavEpoch, RateScheduler

__all__ = ["OutputEncoder", "ENCODERS", "register_encoder", "encoder_class", "encoder_kinds", "check_kind"]


class OutputEncoder(ABC):
    """One output protocol: navigation epochs in, datagrams out (never a socket).

    Class attributes:
        name: the destination ``kind`` (``[[outputs]] kind = ...``).
        float32: the protocol packs values as float32 and cannot take a value beyond the
            float32 range: the server hands it epochs with such values set to NaN.
        from_values: the encoder also has ``encode_values`` (the binary packet's fields
            straight from the server's value row): such destinations are served first,
            before the epoch's :class:`NavEpoch` is built (the latency-critical output).

    Instance attribute ``scheduler``: the :class:`~redins.outputs.RateScheduler` of its
    messages (message name → Hz); ``encode`` decides with it what is due.
    """

    name: ClassVar[str] = ""
    float32: ClassVar[bool] = False
    from_values: ClassVar[bool] = False
    scheduler: RateScheduler

    @classmethod
    @abstractmethod
    def from_config(cls, cfg: Any) -> "OutputEncoder":
        """The encoder of one destination. ``cfg``: its ``[[outputs]]`` table (attributes
        ``rate_hz``, ``rates``, ``system_id``, ...; see ``redins.realtime.config``). Raises
        ValueError for a value the protocol refuses (e.g. an unknown message name).

        Parameters
        ----------
        cfg : DestinationConfig
            The destination's ``[[outputs]]`` table.

        Returns
        -------
        OutputEncoder
            The configured encoder.
        """

    @abstractmethod
    def encode(self, epoch: NavEpoch) -> list[bytes]:
        """The datagrams due at ``epoch`` (each one UDP payload; may be empty).

        Parameters
        ----------
        epoch : NavEpoch
            The navigation epoch (SI, NED, q_b→n).

        Returns
        -------
        list of bytes
            The datagrams due.
        """

    def due_by(self, t: float) -> bool:
        """Would :meth:`encode` send anything for an epoch at time ≤ t (s)? A look ahead
        that changes nothing (the server's output-driven stepping).

        Parameters
        ----------
        t : float
            Epoch time, s.

        Returns
        -------
        bool
            Whether a message is due by ``t``.
        """
        return self.scheduler.any_due_by(t)

    def set_utc(self, epoch_unix: float) -> None:
        """UTC (POSIX s) of t = 0, once known (the server's ``[server] utc``); protocols
        that carry no UTC ignore it.

        Parameters
        ----------
        epoch_unix : float
            UTC of t = 0, POSIX s.
        """


ENCODERS: dict[str, type[OutputEncoder] | str] = {
    "nav": "redins.outputs.navpacket:NavPacketEncoder",
    "mavlink": "redins.outputs.mavlink:MavlinkEncoder",
    "nmea": "redins.outputs.nmea:NmeaEncoder",
}
"""kind → encoder class, or ``"module:Class"`` imported on first use"""


def register_encoder(cls: type[OutputEncoder]) -> type[OutputEncoder]:
    """Register an encoder class under its ``name`` (usable as a class decorator).
    A name already taken by another class is refused.

    Parameters
    ----------
    cls : type
        An :class:`OutputEncoder` subclass with a ``name``.

    Returns
    -------
    type
        ``cls`` (for use as a decorator).
    """
    if not (isinstance(cls, type) and issubclass(cls, OutputEncoder)):
        raise TypeError(f"{cls!r}: an output encoder must subclass OutputEncoder")
    if not cls.name or not cls.name.isidentifier():
        raise ValueError(f"{cls.__name__}: name {cls.name!r} must be a non-empty identifier")
    old = ENCODERS.get(cls.name)
    if old is not None and old is not cls and not (isinstance(old, str) and old.endswith(":" + cls.__name__)):
        raise ValueError(f"output kind {cls.name!r} is already registered ({old})")
    ENCODERS[cls.name] = cls
    return cls


def encoder_kinds() -> list[str]:
    """The registered kinds, sorted.

    Returns
    -------
    list of str
        The registered kinds.
    """
    return sorted(ENCODERS)


def check_kind(kind: str) -> str:
    """``kind`` if registered, else ConfigError naming the known kinds.

    Parameters
    ----------
    kind : str
        A destination kind.

    Returns
    -------
    str
        ``kind``.
    """
    if kind not in ENCODERS:
        raise ConfigError(f"unknown output kind {kind!r}; known: {', '.join(encoder_kinds())}")
    return kind


def encoder_class(kind: str) -> type[OutputEncoder]:
    """The encoder class of ``kind`` (imported on first use); ConfigError if unknown.

    Parameters
    ----------
    kind : str
        A destination kind.

    Returns
    -------
    type
        Its :class:`OutputEncoder` subclass.
    """
    entry = ENCODERS[check_kind(kind)]
    if isinstance(entry, str):
        mod, _, attr = entry.partition(":")
        entry = getattr(importlib.import_module(mod), attr)
        ENCODERS[kind] = entry
    return entry
