"""Measurement and input preprocessing (paper Section V.B-C): a run in, one
:class:`~agrinav.stream.MeasurementStream` out.

- :func:`build_stream` (``build.py``): the whole run at once, vectorized.
- :class:`StreamingPreprocessor` (``streaming.py``): the same math record by record, causal,
  for the online mode.

The per-sensor math lives in ``gps.py``, ``speeds.py``, ``imu.py`` and ``attitude.py``; the
causal IIR filters both paths share in ``iir.py``; the tuning constants in ``settings.py``.
"""

from agrinav.preprocess.build import build_stream
from agrinav.preprocess.settings import PreprocessSettings, RollPitchSource
from agrinav.preprocess.streaming import StreamingPreprocessor

__all__ = ["PreprocessSettings", "RollPitchSource", "StreamingPreprocessor", "build_stream"]
