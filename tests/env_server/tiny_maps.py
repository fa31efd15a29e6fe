"""Hand-made ASCII maps the PettingZoo and Gymnasium tests (and the SB3 example's) share."""

from __future__ import annotations

# 6x8: smaller than the 11x11 window. One push up by agents 0 and 1 delivers the box onto the goals.
TINY = """
########
#.GG..A#
#.BB...#
#.BB...#
#.AA...#
########
"""
