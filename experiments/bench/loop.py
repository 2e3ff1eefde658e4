"""Section ``loop``: the gyro-free tracking loop (:func:`.rate.run_loop_section`)."""

from __future__ import annotations

from .rate import run_loop_section as run_section

__all__ = ["run_section"]
