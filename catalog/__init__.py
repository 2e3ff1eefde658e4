"""starsmear: catalog."""
