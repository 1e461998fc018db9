"""The accommodation laws (thesis chapter 4), position moves, and the safety limits."""
