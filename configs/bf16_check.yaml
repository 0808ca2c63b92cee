# bf16 training against fp32 (scripts/bf16_check.sh): the quickstart's trained baseline
# fine-tuned for 80 steps at a small crop, once per precision and seed, every run from the same
# weights, then scored on the synthetic TEST split. Small because bf16 runs on LibTorch's
# reference kernels on a CPU without AVX-512 (BW/VL/DQ): 14-18 s per step here on 2 AVX2
# cores against 0.6-0.8 s in fp32 (README, "bf16 training against fp32").
include: quickstart.yaml
train:
  name: bf16_check
  restore_ckpt: checkpoints/quickstart/quickstart.pth
  image_size: [32, 64]
  num_steps: 80
  lr: 2.0e-4
  log_freq: 20
  save_latest_ckpt_freq: 10
