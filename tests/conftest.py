import os

# Headless plotting everywhere.
os.environ.setdefault("MPLBACKEND", "Agg")
# One intra-op thread: the tests run serially on small tensors, where torch's thread pool costs far more than it
# gives (measured ~13x slower EM with 2 threads on a loaded 2-core machine).
os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

torch.set_num_threads(1)
