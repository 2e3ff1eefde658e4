"""Sub-commands of the ``starsmear`` CLI (one module each)."""
