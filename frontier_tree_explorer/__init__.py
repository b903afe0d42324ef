"""Local map-based exploration with a frontier tree and a modified BFS (Ryu & Chung 2015)."""

__version__ = '0.1.0'
