"""starsmear.cli: the ``starsmear`` command line, one module per sub-command."""
