"""The paper's networks (Sec. 4.2-4.3): material VAE, MatGen U-Net, ControlNet, global
condition encoders and text prior; size presets; safe model bundles."""
