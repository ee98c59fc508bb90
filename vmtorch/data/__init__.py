"""Babbling data (thesis 4.3.2, 5.2.1, 5.2.2), demonstrations and torch datasets.

* :mod:`vmtorch.data.shards`: shard files + ``manifest.json`` (format, validation, reading);
* :mod:`vmtorch.data.runner`: ``babble(cfg)``, workers, seeding, resumption;
* :mod:`vmtorch.data.babbling`: the five generators (gaze, gaze_arm, projection, peripersonal, attention);
* :mod:`vmtorch.data.datasets`: ``BabblingDataset`` and ``BabblingDataModule``.

Submodules are imported on use (``from vmtorch.data.datasets import BabblingDataset``) so that importing
``vmtorch.data`` stays light and free of pybullet.
"""
