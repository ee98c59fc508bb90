import os

# Headless plotting everywhere.
os.environ.setdefault("MPLBACKEND", "Agg")
