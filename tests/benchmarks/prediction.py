"""The table of docs/analysis.md, "Wave prediction": WVC and wvc_predict in the Fig. 14 set-up, for delays of 50-400 ms
and tissue model errors of +-50 % in stiffness (beta_1) and damping (alpha_1), the errors now and the energy.

    python -m tests.benchmarks.prediction
"""

from __future__ import annotations

from wvc_sim import run
from wvc_sim.presets import make_params

DELAYS_MS = (50, 100, 200, 300, 400)
ERRORS = ((1.0, 1.0), (0.5, 1.0), (1.5, 1.0), (1.0, 0.5), (1.0, 1.5))
"""(model_stiffness, model_damping): the truth, then +-50 % in each."""


def _fig(m: dict) -> str:
    if m["diverged"]:
        return "diverged"
    return f"{1e3 * m['rmse_position_now']:.2f} mm, {m['rmse_force_now']:.3f} N, {m['energy_generated']:.3f} J"


def main() -> None:
    head = ["T", "WVC: x now, F now, energy"] + [f"pred. stiffness ×{s:g}, damping ×{d:g}" for s, d in ERRORS]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for ms in DELAYS_MS:
        p = make_params("paper_fig14_wvc").replace(delay_s=ms / 1e3)
        wvc = run(p).metrics
        cells = [f"{ms} ms", _fig(wvc)]
        for s, d in ERRORS:
            m = run(p.replace(structure="wvc_predict", model_stiffness=s, model_damping=d)).metrics
            if m["diverged"] or wvc["diverged"]:
                cells.append(_fig(m))
                continue
            x = m["rmse_position_now"] / wvc["rmse_position_now"]
            f = m["rmse_force_now"] / wvc["rmse_force_now"]
            cells.append(f"x {x:.2f}×, F {f:.2f}×, {m['energy_generated']:.3f} J")
        print("| " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
