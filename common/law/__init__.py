"""The controller of the paper, one equation family per module (docs/paper.md gives the reading)."""
