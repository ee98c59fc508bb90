"""Torch models: Gaussian mixtures and GMR (``gmm``); SEDS, couplings, IMLE, ... in their own files."""

from vmtorch.models.gmm import GaussianMixture, GMRPlan, em_fit, gmr, kmeans_plusplus, mixture_log_prob, save_gmm

__all__ = ["GaussianMixture", "GMRPlan", "em_fit", "gmr", "kmeans_plusplus", "mixture_log_prob", "save_gmm"]
