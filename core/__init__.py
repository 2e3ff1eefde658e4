"""starsmear.core: the bottom layer -- errors, units, conventions, files; imports nothing of starsmear."""
