# bf16 training against fp32 (scripts/bf16_check.sh): the quickstart's trained baseline
# fine-tuned for 80 steps at a small crop, once per precision and seed, every run from the same
# weights, then scored on the synthetic TEST split. Small because bf16 runs on LibTorch's
# reference kernels, much slower than fp32, on a CPU without AVX-512 (BW/VL/DQ)
# (docs/training.md, "bf16 training against fp32").
include: quickstart.yaml
train:
  name: bf16_check
  restore_ckpt: checkpoints/quickstart/quickstart.pth
  image_size: [32, 64]
  num_steps: 80
  lr: 2.0e-4
  log_freq: 20
  save_latest_ckpt_freq: 10
