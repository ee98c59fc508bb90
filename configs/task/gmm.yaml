# Fit a GaussianMixture by EM (vmtorch.models.gmm) on an (N, D) array; K fixed or selected.
run:
  _target_: vmtorch.models.training.fit_gmm
  _partial_: true
name: gmm              # checkpoint <ckpt_dir>/gmm.pt (kind "gmm")
n_components: 3        # K when select.criterion is null
select:
  criterion: null      # null | bic | cv  (choose K in k_range; cv = k-fold held-out log-likelihood)
  k_range: [1, 2, 3, 4, 5, 6, 7, 8]
  n_folds: 5
max_iter: 200          # EM iterations per restart
tol: 1.0e-5            # stop when the mean log-likelihood per sample changes by less than this
n_init: 3              # k-means++ restarts; the best log-likelihood is kept
kmeans_iter: 10        # Lloyd iterations after k-means++ seeding
reg_covar: 1.0e-6      # added to every covariance diagonal (squared data units), escalated x10 on failure
dtype: float64
device: cpu
key: null              # array name inside an .npz
columns: null          # column indices (or header names for a .csv); null = all
delimiter: ","
plot: true             # gmm_fit.png when D == 2
