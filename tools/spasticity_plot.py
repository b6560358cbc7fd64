"""The README's assessment figure docs/spasticity_fit.png: force against speed with the fit,
for the mild, moderate and severe virtual patients and a healthy one (rehab3d, seed 0,
the default protocol), and the recovered parameters against the patients' own.

`python tools/spasticity_plot.py [--out docs/spasticity_fit.png] [--jobs 2]`
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PATIENTS = ("healthy", "mild", "moderate", "severe")


def one(spec: str) -> dict:
    from therapy.spasticity import AssessParams, run_headless_assessment

    t0 = time.perf_counter()
    out, _ = run_headless_assessment(AssessParams(), "rehab3d", spec, seed=0)
    out["wall_s"] = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "spasticity_fit.png")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from therapy.impairments import PRESET_IMPAIRMENTS
    from therapy.spasticity import ReflexFit

    with ProcessPoolExecutor(a.jobs) as pool:
        outs = list(pool.map(one, PATIENTS))
    fig, axs = plt.subplots(1, 4, figsize=(16, 4.2), sharey=True, constrained_layout=True)
    for ax, spec, out in zip(axs, PATIENTS, outs, strict=True):
        st = out["stretches"]
        v = np.array([s["speed_m_s"] for s in st])
        f = np.array([s["force_n"] for s in st])
        fit = out["fit"]
        ax.plot(v, f, "o", color="tab:blue", ms=4, label="stretches (3 per speed)")
        vv = np.linspace(0, 0.7, 200)
        passive = fit["passive_n"] + fit["passive_damping_ns_per_m"] * vv
        ax.plot(vv, passive, "--", color="0.4", label="passive part")
        rf = ReflexFit(fit["threshold_m_s"], None, fit["gain_ns_per_m"], tuple(fit["gain_ci"]),
                       fit["passive_n"], fit["passive_damping_ns_per_m"], (0, 0), 0, 0,
                       fit["reflex"])
        ax.plot(vv, rf.predict(vv), "-", color="tab:red", label="fit")
        p = PRESET_IMPAIRMENTS.get(spec)
        truth = ("no spasticity" if p is None or p.spasticity_gain_ns_per_m == 0 else
                 f"patient: {p.spasticity_threshold_mps:g} m/s, "
                 f"{p.spasticity_gain_ns_per_m:g} N·s/m")
        got = (f"fit: {fit['threshold_m_s']:.3f} m/s, {fit['gain_ns_per_m']:.2f} N·s/m"
               if fit["reflex"] else f"fit: no reflex (p = {fit['p_value']:.2f})")
        ax.set_title(f"{spec}\n{truth}\n{got}", fontsize=9)
        ax.set_xlabel("hand speed [m/s]")
        ax.grid(True, alpha=0.3)
        print(f"{spec}: {got}; {truth}; wall {out['wall_s']:.1f} s, sim {out['sim_time_s']} s")
    axs[0].set_ylabel("resisting force [N]")
    axs[0].legend(fontsize=8, loc="upper left")
    fig.suptitle(f"Robot-measured spasticity on rehab3d ({time.strftime('%Y-%m-%d')}, "
                 "python tools/spasticity_plot.py)", fontsize=10)
    fig.savefig(a.out, dpi=90)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
