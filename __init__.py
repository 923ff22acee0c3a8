"""smcspo: SMCSPO + extremum seeking co-simulation (placeholder, replaced below)."""
