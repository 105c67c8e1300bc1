"""The seed ranges every training, tuning, validation and held-out comparison draws from (one home)."""

TRAIN_SEEDS = (0, 1_000_000)  # [lo, hi): training and rule tuning draw episodes from here
VAL_SEEDS = (1_000_000, 1_000_300)  # validation during training (best model selection), of [1e6, 2e6)
HELD_OUT_SEED = 2_000_000  # held-out comparisons start here; never used for training, tuning or validation
