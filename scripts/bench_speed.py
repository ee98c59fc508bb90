"""Speed benchmark of the project's hot paths, as named sections (``sections=[gmr]``).

    python scripts/bench_speed.py                       # every section in configs/bench_speed.yaml
    python scripts/bench_speed.py sections=[gmr] repeats=11 hydra.run.dir=outputs/bench_speed

Section ``gmr`` (issue 3): GMR single-query latency and batched throughput against the ``gmr`` package's
``GMM(n_components, priors, means, covariances).predict(in_idx, X)`` on IDENTICAL parameters, in the same
run; the float32 deviation from the package's float64 results; one CDS-sized step (thesis Algorithm 1:
eye DS -> eye-arm coupling -> arm DS -> arm-hand coupling -> hand DS, five GMR calls) against the same
step with the package. Every time is the median over ``repeats`` repetitions.

Section ``imle`` (issue 6, ``vmtorch.experiments.imle_bench``): the IMLE gaze-arm inverse, single query and 1000
batched, against pybullet ``calculateInverseKinematics`` (default and stopped at IMLE-like accuracy) and
pytorch-kinematics ``PseudoInverseIK``, interleaved in one run, plus the gaze map's latency; palm errors measured
in pybullet. Needs a ``gaze_arm`` babbling folder not used for training (``imle.targets``).

A later issue adds a section by writing ``def bench_<name>(cfg, section_cfg) -> dict`` and registering it in
``SECTIONS``; each section returns flat metrics (prefixed with its name) and table rows.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Callable

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from vmtorch.models.gmm import GaussianMixture, gmr
from vmtorch.utils import write_metrics


def _median_times(fns: dict[str, Callable[[], object]], repeats: int) -> tuple[dict[str, float], dict[str, float]]:
    """Median and minimum wall time (s) over ``repeats`` of each function, after one warm-up call each.

    The functions are interleaved (one call of each per repetition), so that the ours/reference ratios
    are not biased by load that changes during the run (the benchmark machine may be shared). The
    minimum ("best of") is the least load-sensitive estimate; the median is the headline figure.
    """
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}, {k: min(v) for k, v in times.items()}


def _random_mixture(rng: np.random.Generator, K: int, D: int, cond: float = 0.5):
    """Priors (K,), means (K, D), SPD covariances (K, D, D) with eigenvalues >= ``cond``."""
    priors = rng.random(K) + 0.2
    priors /= priors.sum()
    means = rng.normal(size=(K, D))
    A = rng.normal(size=(K, D, D)) / np.sqrt(D)
    cov = A @ np.swapaxes(A, -1, -2) + cond * np.eye(D)
    return priors, means, cov


def _conditioned_mixture(rng: np.random.Generator, K: int, D: int, kappa: float):
    """Like :func:`_random_mixture` but every covariance has condition number ``kappa`` (random rotation)."""
    priors, means, _ = _random_mixture(rng, K, D)
    Q, _ = np.linalg.qr(rng.normal(size=(K, D, D)))
    eig = np.logspace(0.0, -np.log10(kappa), D)
    return priors, means, (Q * eig) @ np.swapaxes(Q, -1, -2)


def _rel_error(out: np.ndarray, ref: np.ndarray) -> float:
    """max |out - ref| / max |ref|, per output dimension, maximised over dimensions (scale-relative)."""
    return float((np.abs(out - ref).max(0) / np.abs(ref).max(0)).max())


def bench_gmr(cfg: DictConfig, sc: DictConfig) -> tuple[dict, list[list]]:
    """GMR latency / throughput / accuracy against the ``gmr`` package, and one CDS step."""
    from gmr import GMM

    rng = np.random.default_rng(int(cfg.seed))
    dev = torch.device(cfg.device)
    sync = (lambda: torch.cuda.synchronize(dev)) if dev.type == "cuda" else (lambda: None)
    R = int(cfg.repeats)
    metrics: dict = {}
    rows: list[list] = []
    errs32, errs64 = [], []
    for case in sc.cases:
        K, din, dout = int(case.n_components), int(case.d_in), int(case.d_out)
        tag = f"gmr_k{K}_d{din}"
        priors, means, cov = _random_mixture(rng, K, din + dout)
        in_idx = list(range(din))
        ref_model = GMM(n_components=K, priors=priors, means=means, covariances=cov)
        gm64 = GaussianMixture.from_params(priors, means, cov).to(dev).requires_grad_(False)
        gm32 = GaussianMixture.from_params(priors, means, cov).float().to(dev).requires_grad_(False)
        # queries spread over the data (sampled from the mixture's input marginal)
        Xq = ref_model.sample(int(sc.n_batched))[:, :din]
        X32 = torch.as_tensor(Xq, dtype=torch.float32, device=dev)
        X64 = torch.as_tensor(Xq, dtype=torch.float64, device=dev)
        ns = int(sc.n_single)
        singles_np = [Xq[i : i + 1] for i in range(ns)]
        singles_t = [X32[i : i + 1] for i in range(ns)]

        ref_out = ref_model.predict(in_idx, Xq)
        with torch.inference_mode():
            out32 = gm32.condition(in_idx, X32).cpu().double().numpy()
            out64 = gm64.condition(in_idx, X64).cpu().numpy()
            fout32 = gmr(gm32.log_priors, gm32.means, gm32.scale_tril, in_idx, X32).cpu().double().numpy()
        e32, e64, ef32 = _rel_error(out32, ref_out), _rel_error(out64, ref_out), _rel_error(fout32, ref_out)
        errs32.append(max(e32, ef32))
        errs64.append(e64)

        def ref_single():
            for x in singles_np:
                ref_model.predict(in_idx, x)

        def ours_single():
            for x in singles_t:
                gm32.condition(in_idx, x)
            sync()

        def func_single():
            lp, mu, L = gm32.log_priors, gm32.means, gm32.scale_tril
            for x in singles_t:
                gmr(lp, mu, L, in_idx, x)
            sync()

        def ours_batched():
            gm32.condition(in_idx, X32)
            sync()

        def func_batched():
            gmr(gm32.log_priors, gm32.means, gm32.scale_tril, in_idx, X32)
            sync()

        with torch.inference_mode():
            t, tmin = _median_times({"ref_1": ref_single, "ours_1": ours_single, "func_1": func_single,
                                     "ref_b": lambda: ref_model.predict(in_idx, Xq), "ours_b": ours_batched,
                                     "func_b": func_batched}, R)
        best = {k: tmin[f"ref_{k[-1]}"] / tmin[k] for k in ("ours_1", "func_1", "ours_b", "func_b")}
        t_ref_1, t_1, t_f1 = t["ref_1"] / ns, t["ours_1"] / ns, t["func_1"] / ns
        t_ref_b, t_b, t_fb = t["ref_b"], t["ours_b"], t["func_b"]
        m = {
            f"{tag}_single_ms": 1e3 * t_1,
            f"{tag}_single_functional_ms": 1e3 * t_f1,
            f"{tag}_single_ref_ms": 1e3 * t_ref_1,
            f"{tag}_batched_ms": 1e3 * t_b,
            f"{tag}_batched_functional_ms": 1e3 * t_fb,
            f"{tag}_batched_ref_ms": 1e3 * t_ref_b,
            f"{tag}_single_speedup": t_ref_1 / t_1,
            f"{tag}_single_functional_speedup": t_ref_1 / t_f1,
            f"{tag}_batched_speedup": t_ref_b / t_b,
            f"{tag}_batched_functional_speedup": t_ref_b / t_fb,
            f"{tag}_single_speedup_best": best["ours_1"],
            f"{tag}_batched_speedup_best": best["ours_b"],
            f"{tag}_rel_error_f32": max(e32, ef32),
            f"{tag}_rel_error_f64": e64,
        }
        metrics.update(m)
        nb = int(sc.n_batched)
        rows += [
            [f"K={K} {din}->{dout} single (cached plan)", 1e6 * t_1, 1e6 * t_ref_1, t_ref_1 / t_1, best["ours_1"],
             "us/query"],
            [f"K={K} {din}->{dout} single (functional gmr)", 1e6 * t_f1, 1e6 * t_ref_1, t_ref_1 / t_f1,
             best["func_1"], "us/query"],
            [f"K={K} {din}->{dout} batched {nb} (cached plan)", 1e3 * t_b, 1e3 * t_ref_b, t_ref_b / t_b,
             best["ours_b"], "ms/batch"],
            [f"K={K} {din}->{dout} batched {nb} (functional gmr)", 1e3 * t_fb, 1e3 * t_ref_b, t_ref_b / t_fb,
             best["func_b"], "ms/batch"],
        ]
        print(f"[gmr] K={K} {din}->{dout}: float32 rel. error {max(e32, ef32):.2e}, float64 {e64:.2e} "
              f"(max |ours - gmr| / max |gmr| per output dim, {nb} queries)")

    # ---- float32 accuracy against the conditioning of the covariances (error only, no timing) -----------
    for kappa in sc.error_sweep.condition_numbers:
        kappa = float(kappa)
        K, din, dout = int(sc.error_sweep.n_components), int(sc.error_sweep.d_in), int(sc.error_sweep.d_out)
        priors, means, cov = _conditioned_mixture(rng, K, din + dout, kappa)
        ref_model = GMM(n_components=K, priors=priors, means=means, covariances=cov)
        Xq = ref_model.sample(int(sc.n_batched))[:, :din]
        ref_out = ref_model.predict(list(range(din)), Xq)
        gm32 = GaussianMixture.from_params(priors, means, cov).float().to(dev).requires_grad_(False)
        X32 = torch.as_tensor(Xq, dtype=torch.float32, device=dev)
        with torch.inference_mode():
            e_plan = _rel_error(gm32.condition(list(range(din)), X32).cpu().double().numpy(), ref_out)
            e_func = _rel_error(gmr(gm32.log_priors, gm32.means, gm32.scale_tril, list(range(din)), X32)
                                .cpu().double().numpy(), ref_out)
        tag = f"gmr_f32_rel_error_kappa_{kappa:.0e}".replace("+0", "").replace("+", "")
        metrics[tag] = e_plan
        metrics[tag.replace("gmr_f32", "gmr_functional_f32")] = e_func
        print(f"[gmr] float32, covariance condition number {kappa:.0e} (K={K} {din}->{dout}): rel. error "
              f"{e_plan:.2e} cached plan, {e_func:.2e} functional gmr")

    first = f"gmr_k{int(sc.cases[0].n_components)}_d{int(sc.cases[0].d_in)}"
    metrics["gmr_single_speedup"] = metrics[f"{first}_single_speedup"]
    metrics["gmr_batched_speedup"] = metrics[f"{first}_batched_speedup"]
    metrics["gmr_single_speedup_best"] = metrics[f"{first}_single_speedup_best"]
    metrics["gmr_batched_speedup_best"] = metrics[f"{first}_batched_speedup_best"]
    metrics["gmr_max_rel_error"] = max(errs32)
    metrics["gmr_max_rel_error_f64"] = max(errs64)

    # ---- one CDS step (thesis 3.2.2, Algorithm 1), five GMR calls of thesis sizes -------------------------
    blocks = {}
    for name, b in sc.cds.blocks.items():
        K, din, dout = int(b.n_components), int(b.d_in), int(b.d_out)
        pri, mu, cv = _random_mixture(rng, K, din + dout)
        blocks[name] = (
            GaussianMixture.from_params(pri, mu, cv).float().to(dev).requires_grad_(False),
            GMM(n_components=K, priors=pri, means=mu, covariances=cv),
            list(range(din)),
        )
    dt = float(sc.cds.dt)
    d_e, d_a, d_h = (int(sc.cds.blocks[n].d_in) for n in ("eye_ds", "arm_ds", "hand_ds"))
    s0 = rng.normal(size=d_e + d_a + d_h)

    def cds_step_torch(xe, xa, xh):
        f = {n: (gm, idx) for n, (gm, _, idx) in blocks.items()}
        xe = xe + dt * f["eye_ds"][0].condition(f["eye_ds"][1], xe)
        xa_des = f["eye_arm"][0].condition(f["eye_arm"][1], torch.linalg.vector_norm(xe, dim=-1, keepdim=True))
        xa = xa + dt * f["arm_ds"][0].condition(f["arm_ds"][1], xa - xa_des)
        xh_des = f["arm_hand"][0].condition(f["arm_hand"][1], torch.linalg.vector_norm(xa, dim=-1, keepdim=True))
        xh = xh + dt * f["hand_ds"][0].condition(f["hand_ds"][1], xh - xh_des)
        return xe, xa, xh

    def cds_step_ref(xe, xa, xh):
        f = {n: (g, idx) for n, (_, g, idx) in blocks.items()}
        xe = xe + dt * f["eye_ds"][0].predict(f["eye_ds"][1], xe)
        xa_des = f["eye_arm"][0].predict(f["eye_arm"][1], np.linalg.norm(xe, axis=-1, keepdims=True))
        xa = xa + dt * f["arm_ds"][0].predict(f["arm_ds"][1], xa - xa_des)
        xh_des = f["arm_hand"][0].predict(f["arm_hand"][1], np.linalg.norm(xa, axis=-1, keepdims=True))
        xh = xh + dt * f["hand_ds"][0].predict(f["hand_ds"][1], xh - xh_des)
        return xe, xa, xh

    st_np = (s0[None, :d_e], s0[None, d_e : d_e + d_a], s0[None, d_e + d_a :])
    st_t = tuple(torch.as_tensor(s, dtype=torch.float32, device=dev) for s in st_np)
    inner = int(sc.cds.inner)

    def run_torch():
        s = st_t
        for _ in range(inner):
            s = cds_step_torch(*s)
        sync()

    def run_ref():
        s = st_np
        for _ in range(inner):
            s = cds_step_ref(*s)

    with torch.inference_mode():
        t, tmin = _median_times({"ours": run_torch, "ref": run_ref}, R)
        t_cds, t_cds_ref = t["ours"] / inner, t["ref"] / inner
        # the same trajectory as the package (float32 vs float64): the step is implemented identically
        s_t, s_r = st_t, st_np
        for _ in range(5):
            s_t, s_r = cds_step_torch(*s_t), cds_step_ref(*s_r)
        cds_err = max(float(np.abs(a.cpu().double().numpy() - b).max()) for a, b in zip(s_t, s_r))
    metrics.update(cds_step_ms=1e3 * t_cds, cds_step_ref_ms=1e3 * t_cds_ref, cds_step_speedup=t_cds_ref / t_cds,
                   cds_step_best_ms=1e3 * tmin["ours"] / inner, cds_step_max_abs_diff=cds_err)
    sizes = ", ".join(f"{int(b.d_in)}->{int(b.d_out)}" for b in sc.cds.blocks.values())
    sizes += f", K={'/'.join(str(int(b.n_components)) for b in sc.cds.blocks.values())}"
    rows.append([f"CDS step (5 GMR calls: {sizes})", 1e3 * t_cds, 1e3 * t_cds_ref, t_cds_ref / t_cds,
                 tmin["ref"] / tmin["ours"], "ms/step"])
    return metrics, rows


def _bench_imle(cfg: DictConfig, section_cfg: DictConfig) -> tuple[dict, list[list]]:
    """IMLE gaze-arm inverse vs pybullet IK and pytorch-kinematics PseudoInverseIK (issue 6's section)."""
    from vmtorch.experiments.imle_bench import bench_imle

    return bench_imle(cfg, section_cfg)


SECTIONS: dict[str, Callable[[DictConfig, DictConfig], tuple[dict, list[list]]]] = {
    "gmr": bench_gmr,
    "imle": _bench_imle,
}


def _table(rows: list[list]) -> str:
    head = ["case", "vmtorch (median)", "reference (median)", "speedup (median)", "speedup (best of)", "unit"]
    body = [[r[0], f"{r[1]:.3f}", f"{r[2]:.3f}", f"{r[3]:.1f}x", f"{r[4]:.1f}x", r[5]] for r in rows]
    w = [max(len(str(x[i])) for x in [head] + body) for i in range(len(head))]
    fmt = lambda r: "| " + " | ".join(str(c).ljust(w[i]) for i, c in enumerate(r)) + " |"
    return "\n".join([fmt(head), "|" + "|".join("-" * (x + 2) for x in w) + "|"] + [fmt(r) for r in body])


def bench_speed(cfg: DictConfig, out_dir: str | Path) -> tuple[dict, dict]:
    """Run the sections named in ``cfg.sections``; write ``metrics.json`` and ``speed.md`` into ``out_dir``."""
    unknown = [s for s in cfg.sections if s not in SECTIONS]
    if unknown:
        raise ValueError(f"unknown benchmark section(s) {unknown}; available: {sorted(SECTIONS)}")
    torch.manual_seed(int(cfg.seed))
    if cfg.threads is not None:
        torch.set_num_threads(int(cfg.threads))
    metrics: dict = {}
    tables: dict = {}
    for name in cfg.sections:
        m, rows = SECTIONS[name](cfg, cfg[name])
        metrics.update(m)
        tables[name] = _table(rows)
        print(f"\n## {name}  (device {cfg.device}, torch threads {torch.get_num_threads()}, "
              f"median of {cfg.repeats} repeats)\n{tables[name]}")
    out_dir = Path(out_dir)
    write_metrics(out_dir, metrics)
    (out_dir / "speed.md").write_text("\n\n".join(f"## {k}\n\n{v}\n" for k, v in tables.items()))
    return metrics, {"tables": tables}


@hydra.main(config_path="../configs", config_name="bench_speed", version_base="1.3")
def main(cfg: DictConfig) -> None:
    out_dir = hydra.core.hydra_config.HydraConfig.get().runtime.output_dir
    print(OmegaConf.to_yaml(cfg))
    bench_speed(cfg, out_dir)


if __name__ == "__main__":
    main()
