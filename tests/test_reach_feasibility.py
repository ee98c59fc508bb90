"""Workspace feasibility of the reach suite (grasp + lift + fixation, no physics): the check must separate
glasses the iCub can take from those out of its reach."""

from pathlib import Path

from omegaconf import OmegaConf

from vmtorch.experiments.reach_eval import workspace_feasibility

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_feasibility_is_high_on_the_table_and_zero_far_above_the_shoulder():
    cfg = OmegaConf.load(CONFIGS / "reach_feasibility.yaml")
    cfg.n, cfg.z_m, cfg.lift_m, cfg.progress = 2, [0.03, 0.45], [0.08], False
    cfg.ckpt = str(CONFIGS.parent / "checkpoints" / "cds.pt")
    m, obj = workspace_feasibility(cfg)
    assert m["feasible_lift8cm_z450mm"] == 0.0  # 45 cm above the table: out of the arm's reach
    assert m["feasible_lift8cm_z30mm"] >= 0.5  # corners of the suite's box at a low support column
    assert obj["feasible"][0.08].shape == (2, 2, 2)
