"""Running a scenario: in one process or distributed, and what a run leaves (series, summary, figures)."""
