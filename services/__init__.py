"""The four processes of the system, and what runs, records, measures and commands them."""
