"""Place descriptors: BoSW, BoSWP (the paper's) and BoSWD (word pairs by distance)."""

from .bosw import bosw, boswp, pair_edges
from .pairs import BOSWD_DIM, boswd

__all__ = ["BOSWD_DIM", "bosw", "boswd", "boswp", "pair_edges"]
