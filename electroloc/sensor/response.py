"""A sensor's response: per-channel gain and offset between the model and the instrument.

A real instrument reports ``y = gain * g(x) + offset`` per channel, where
``g`` is the physical model: an amplifier's gain error, an electrode's
offset. The same affine form describes

* the truth's imperfections in a simulation (``truth`` in a scenario), and
* an observer's belief about them (its calibration, or the choice of the
  free current ``I_0`` it compares with).

:class:`ResponseBound` wraps any bound sensor with a :class:`Response`;
the Jacobian scales with the gain.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .base import BoundSensor

__all__ = ["Response", "ResponseBound", "SubsetBound"]


@dataclass(frozen=True)
class Response:
    """Per-channel ``gain`` (1) and ``offset`` (A), in channel order."""

    gain: tuple[float, ...]
    offset: tuple[float, ...]

    @classmethod
    def identity(cls, n_channels: int) -> Response:
        return cls((1.0,) * n_channels, (0.0,) * n_channels)

    @classmethod
    def from_mappings(cls, channels: Sequence[str], gain: Mapping[str, float] | None = None,
                      offset: Mapping[str, float] | None = None) -> Response:
        gain, offset = dict(gain or {}), dict(offset or {})
        return cls(tuple(float(gain.get(c, 1.0)) for c in channels), tuple(float(offset.get(c, 0.0)) for c in channels))

    @property
    def is_identity(self) -> bool:
        return all(g == 1.0 for g in self.gain) and all(o == 0.0 for o in self.offset)

    def apply(self, values: np.ndarray) -> np.ndarray:
        """``gain * values + offset`` along the last axis (channels)."""
        return np.asarray(values, dtype=np.float64) * np.asarray(self.gain) + np.asarray(self.offset)


class _WrappedBound(BoundSensor):
    """A bound sensor built on another (``inner``), whose validity domain it keeps."""

    def __init__(self, inner: BoundSensor):
        super().__init__(inner.model, inner.params)
        self.inner = inner

    def margin(self, d: Any, alpha: Any) -> Any:
        return self.inner.margin(d, alpha)

    def margin_scalar(self, d: float, alpha: float) -> float:
        return self.inner.margin_scalar(d, alpha)

    def domain_reason(self) -> str:
        return self.inner.domain_reason()


class ResponseBound(_WrappedBound):
    """A bound sensor seen through a :class:`Response`."""

    def __init__(self, inner: BoundSensor, response: Response):
        super().__init__(inner)
        self.response = response
        m = len(self.channels)
        if len(response.gain) != m or len(response.offset) != m:
            raise ValueError(f"a response for {m} channels needs {m} gains and offsets")

    def fused(self, d: Any, alpha: Any) -> list:
        out = list(self.inner.fused(d, alpha))
        m = len(self.channels)
        g, o = self.response.gain, self.response.offset
        for j in range(m):
            out[j] = g[j] * out[j] + o[j]
            out[m + 2 * j] = g[j] * out[m + 2 * j]
            out[m + 2 * j + 1] = g[j] * out[m + 2 * j + 1]
        return out

    def fused_scalar(self, d: float, alpha: float) -> list:
        out = list(self.inner.fused_scalar(d, alpha))
        m = len(self.channels)
        g, o = self.response.gain, self.response.offset
        for j in range(m):
            out[j] = g[j] * out[j] + o[j]
            out[m + 2 * j] = g[j] * out[m + 2 * j]
            out[m + 2 * j + 1] = g[j] * out[m + 2 * j + 1]
        return out

    def free_values(self) -> np.ndarray:
        return self.response.apply(self.inner.free_values())


class SubsetBound(_WrappedBound):
    """A bound sensor restricted to some of its channels (a truth model standing for a sensor with fewer)."""

    def __init__(self, inner: BoundSensor, channels: Sequence[str]):
        super().__init__(inner)
        self.channels = tuple(channels)
        self._index = [inner.channels.index(c) for c in channels]
        self.angular = tuple(inner.angular[j] for j in self._index)

    def fused(self, d: Any, alpha: Any) -> list:
        out = list(self.inner.fused(d, alpha))
        m = len(self.inner.channels)
        return [out[j] for j in self._index] + [v for j in self._index for v in (out[m + 2 * j], out[m + 2 * j + 1])]

    def free_values(self) -> np.ndarray:
        return np.asarray(self.inner.free_values())[self._index]
