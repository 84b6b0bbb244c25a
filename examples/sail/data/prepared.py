"""A split ready for training and evaluation: its samples, their long-tail attributes and the
predictor's input (`Scenes`)."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from .samples import AgentSamples, LongTailAttributes, long_tail_attributes
from .scenes import Scenes

__all__ = ["Prepared", "prepare"]


@dataclass(frozen=True)
class Prepared:
    """The samples of a split, their long-tail attributes and the predictor's input."""

    samples: AgentSamples
    attributes: LongTailAttributes
    scenes: Scenes

    def __len__(self) -> int:
        return len(self.samples)

    def select(self, indices: Tensor) -> Prepared:
        """The samples at ``indices`` with their attributes."""
        samples = self.samples.select(indices)
        return Prepared(samples, self.attributes.select(indices), Scenes.from_samples(samples))


def prepare(samples: AgentSamples, baseline_fde: Tensor | None = None) -> Prepared:
    """The samples with their attributes (see `data.long_tail_attributes`) and each agent
    once, in its own frame (`data.scenes.Scenes`)."""
    return Prepared(
        samples, long_tail_attributes(samples, baseline_fde), Scenes.from_samples(samples)
    )
