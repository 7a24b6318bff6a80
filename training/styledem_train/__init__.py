"""StyleDEM trainer: StyleGAN2 generator (and, later, pSp encoder) on heightfield patches.

Used only to produce models; everything a user runs is in Rust. The dataset is
cut by `styledem dataset`; the trained nets are exported as safetensors in the
tensor names the candle networks load.
"""
