"""PyTorch reference of the FlowSSC networks (docs/model-spec.md), for parity with the Rust runtime."""

from .config import Config
from .model import FlowSSC
from .noise import NoiseStream, canvas_noise

__all__ = ["Config", "FlowSSC", "NoiseStream", "canvas_noise"]
