"""The collaborative world model: fact store, condition evaluation, Algorithm 2."""

from .model import WorldModel
from .store import LOCAL, FactDecl, FactStore

__all__ = ["LOCAL", "FactDecl", "FactStore", "WorldModel"]
