"""Critical damping of the admittance, eq. (7), in the paper's and the mass-normalized form."""

from __future__ import annotations

import numpy as np

DAMPING_VARIANTS = ("paper", "critical")


def damping(kp: np.ndarray, mass_kg: np.ndarray, variant: str) -> np.ndarray:
    """Kd [N s/m]: "paper" is 2*sqrt(Kp) as printed in eq. (7); "critical" is 2*sqrt(Kp*M).

    With M = 7 kg the paper's form is a damping ratio of 1/sqrt(7) = 0.38 (ERRATA.md).
    """
    if variant == "paper":
        return 2.0 * np.sqrt(kp)
    if variant == "critical":
        return 2.0 * np.sqrt(kp * mass_kg)
    raise ValueError(f"damping variant must be one of {DAMPING_VARIANTS}, got {variant!r}")
