"""The seed paper's numbers (../shared/paper, Tables 1 and 2), as printed: "x10^-3", units unstated
(the paper's simulator coordinates). Ours are millimetres on the table; compare orders and rankings,
not values."""

from __future__ import annotations

# Table 1: single-step mean position error, (mean, std) x 1e-3, per model and view.
TABLE1: dict[str, dict[str, tuple[float, float]]] = {
    "forw": {"top": (0.309, 0.12), "angled": (0.317, 0.09)},
    "forwinv": {"top": (0.293, 0.08), "angled": (0.266, 0.02)},
    "in": {"top": (0.112, 0.003), "angled": (0.109, 0.008)},
    "visin": {"top": (0.107, 0.006), "angled": (0.121, 0.03)},
    "kinet": {"top": (0.122, 0.01), "angled": (0.129, 0.02)},
    "kinet-deterministic": {"top": (0.127, 0.03), "angled": (0.133, 0.01)},
    "kinet-no-ctr": {"top": (0.173, 0.02), "angled": (0.169, 0.05)},
}

# Table 2: distance to goal after MPC, (mean, std) x 1e-3: view -> model -> geometry -> objects.
_T2 = {
    "top": {
        "kinet": {
            "train": [(0.24, 0.02), (0.22, 0.01), (0.18, 0.03), (0.54, 0.01), (0.86, 0.08)],
            "ood": [(0.31, 0.01), (0.58, 0.02), (0.21, 0.01), (0.63, 0.13), (1.73, 0.16)],
        },
        "kinet-deterministic": {
            "train": [(0.25, 0.02), (0.26, 0.02), (0.19, 0.06), (0.68, 0.09), (0.94, 0.06)],
            "ood": [(0.34, 0.05), (0.65, 0.03), (0.28, 0.08), (0.89, 0.11), (2.01, 0.14)],
        },
        "forw": {
            "train": [(1.18, 0.12), (1.07, 0.08), (0.65, 0.13), (1.87, 0.15), (1.95, 0.12)],
            "ood": [(1.13, 0.07), (1.02, 0.05), (0.89, 0.11), (1.96, 0.13), (3.12, 0.10)],
        },
    },
    "angled": {
        "kinet": {
            "train": [(0.21, 0.04), (0.21, 0.03), (0.19, 0.02), (0.51, 0.02), (0.89, 0.13)],
            "ood": [(0.35, 0.04), (0.53, 0.06), (0.20, 0.05), (0.65, 0.07), (1.64, 0.11)],
        },
        "kinet-deterministic": {
            "train": [(0.28, 0.01), (0.22, 0.05), (0.19, 0.03), (0.57, 0.12), (1.05, 0.16)],
            "ood": [(0.36, 0.08), (0.59, 0.07), (0.31, 0.08), (0.96, 0.09), (2.17, 0.10)],
        },
        "forw": {
            "train": [(1.09, 0.08), (1.12, 0.12), (0.98, 0.11), (1.33, 0.15), (1.48, 0.12)],
            "ood": [(1.34, 0.07), (1.27, 0.09), (1.16, 0.09), (2.25, 0.13), (3.20, 0.19)],
        },
    },
}


def table2(view: str, model: str, geometry: str, objects: int) -> tuple[float, float] | None:
    """The paper's Table 2 cell, or None where it has none."""
    try:
        return _T2[view][model][geometry][objects - 1]
    except (KeyError, IndexError):
        return None
