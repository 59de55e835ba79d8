# Training mixture (rhinovla_data/mixture.py documents every key). Runnable as is:
#   uv run rhinovla-mix configs/mix.yaml --dry-run
# The four `demo:` datasets (three robots: AgiBot G1 grippers, G1 dexterous hands, Galbot G1) are built under data/demo/ on first use (data/ is git-ignored);
# point RHINOVLA_DATA_DIR or --data-dir elsewhere to keep them out of the checkout.
alpha: 0.43            # p_i = w_i N_i^alpha / sum_j w_j N_j^alpha  (SPEC section 5)
horizon: 30            # action chunk H
image_size: 256        # views resized to 256 x 256
views: [head_rgb, left_wrist_rgb, right_wrist_rgb]
missing_view: drop     # drop: absent views are masked (view_mask); error: refuse the mixture
normalization: quantile  # q01/q99 -> [-1, 1]; or zscore
loss_weights: {}       # slot group -> weight (default 1.0; reserved is always 0), e.g. {grippers: 2.0}
seed: 0
data_dir: data         # relative dataset paths resolve here (relative to the repo root)
datasets:
  - {name: agibot_g1, path: demo/agibot_g1, demo: agibot_g1}
  - {name: agibot_g1_dexhand, path: demo/agibot_g1_dexhand, demo: agibot_g1_dexhand}
  - {name: agibot_g1_small, path: demo/agibot_g1_small, demo: agibot_g1_small}
  - {name: galbot_g1, path: demo/galbot_g1, demo: galbot_g1}
