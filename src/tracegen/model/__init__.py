"""The TraceGen model: encoders, Prismatic fusion, CogVideoX flow decoder, presets and checkpoints.

Importing this package imports torch; the CLI imports it lazily.
"""

from tracegen.model.config import (
    PRESETS,
    DecoderConfig,
    FlowConfig,
    FusionConfig,
    ImageEncoderConfig,
    TextEncoderConfig,
    TraceGenConfig,
    load_config,
)
from tracegen.model.tracegen import TraceGen

__all__ = [
    "PRESETS",
    "DecoderConfig",
    "FlowConfig",
    "FusionConfig",
    "ImageEncoderConfig",
    "TextEncoderConfig",
    "TraceGen",
    "TraceGenConfig",
    "load_config",
]
