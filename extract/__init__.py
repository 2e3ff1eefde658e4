"""starsmear: extract."""
