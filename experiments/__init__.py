"""starsmear: experiments."""
