"""Contrastive losses: AMCL (with its negative queue) and FDCL."""

from .amcl import AMCLLoss, NegativeQueue
from .fdcl import FDCLLoss

__all__ = ["AMCLLoss", "FDCLLoss", "NegativeQueue"]
