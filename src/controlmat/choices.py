"""The names of the options that the command line offers, in a module without torch, so that
`controlmat --help` builds its parser at once; the modules that implement them import their
names from here."""

#: Capture colour anchoring (material.colour).
COLOUR_MODES = ("off", "mean", "local", "detail", "photo")
#: What the denoising starts from (pipeline).
INIT_MODES = ("mean", "noise", "photo", "heuristic", "levels", "estimate", "estimator")
#: Patched diffusion (diffusion.patching).
PATCH_MODES = ("grid", "overlap", "full")
#: Patched VAE decoding (diffusion.decode).
DECODE_MODES = ("full", "naive", "overlap", "mean-match")
#: Noise schedules and network outputs (diffusion.schedule).
SCHEDULES = ("scaled_linear", "zero_snr")
PREDICTIONS = ("epsilon", "v")
#: Training stages (train.config).
STAGES = ("vae", "matgen", "controlnet", "prior", "levels", "estimator")
#: Tone mappings of the renders (render.tonemap).
TONEMAPS = ("clip", "reinhard", "aces")
