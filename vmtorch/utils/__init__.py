"""Small shared helpers: checkpoints, metrics files, seeding."""

from vmtorch.utils.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from vmtorch.utils.metrics import write_metrics
from vmtorch.utils.seeding import seed_everything

__all__ = ["CheckpointError", "load_checkpoint", "save_checkpoint", "write_metrics", "seed_everything"]
