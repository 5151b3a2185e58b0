"""Place descriptors: Bag of Semantic Words (BoSW) and Bag of Semantic Word Pairs (BoSWP)."""

from .bosw import bosw, boswp, pair_edges

__all__ = ["bosw", "boswp", "pair_edges"]
