"""starsmear: sim."""
