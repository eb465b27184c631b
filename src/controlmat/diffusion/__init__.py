"""ControlMat sampling (paper Sec. 5): DDIM with classifier-free guidance as a loop over a
denoise callable, and the wrappers that make it ControlMat: noise rolling, patched and
multiscale diffusion, patched decoding and border inpainting."""
