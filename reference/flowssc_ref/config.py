"""Model configs: the same TOML files as the Rust side (config/models/*.toml)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PRESETS = ("tiny", "edge", "paper")


@dataclass
class Config:
    """Typed view of a model config (field meanings: docs/model-spec.md)."""

    raw: dict

    @classmethod
    def load(cls, name_or_path: str) -> "Config":
        path = REPO / "config" / "models" / f"{name_or_path}.toml" if name_or_path in PRESETS else Path(name_or_path)
        with open(path, "rb") as f:
            return cls(tomllib.load(f))

    @property
    def name(self) -> str:
        return self.raw["name"]

    @property
    def grid(self) -> list[int]:
        return self.raw["grid"]["size"]

    @property
    def classes(self) -> int:
        return self.raw["grid"]["classes"]

    @property
    def extent_min(self) -> list[float]:
        return self.raw["grid"]["extent-min"]

    @property
    def extent_max(self) -> list[float]:
        return self.raw["grid"]["extent-max"]

    @property
    def triplane_size(self) -> list[int]:
        return self.raw["triplane"]["size"]

    @property
    def channels(self) -> int:
        return self.raw["triplane"]["channels"]

    @property
    def enc(self) -> dict:
        return self.raw["vae"]["encoder"]

    @property
    def dec(self) -> dict:
        return self.raw["vae"]["decoder"]

    @property
    def coarse(self) -> dict:
        return self.raw["coarse"]

    @property
    def dit(self) -> dict:
        return self.raw["dit"]

    @property
    def sampler(self) -> dict:
        return self.raw["sampler"]

    def canvas(self) -> tuple[int, int]:
        h, w, d = self.triplane_size
        return h + d, w + d
