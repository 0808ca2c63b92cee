# DEFOM-Stereo ViT-S: Scene Flow pre-training, the reference recipe
# (scripts/train_sceneflow_vits.sh + train_stereo.py defaults; ../shared/REFERENCE.md):
# AdamW + one-cycle at lr 2e-4, batch 8, 200k steps, crop 320x736, 18 iterations of which the
# first 8 are scale updates. Produces the checkpoint the fine-tuning configs start from.
# The reference ran this with --mixed_precision (fp16 AMP) on 2 GPUs; precision here stays fp32
# (set model.precision=bf16 to trade accuracy for speed).
model:
  dinov2_encoder: vits
  idepth_scale: 0.5
  hidden_dims: [128, 128, 128]
  corr_levels: 2
  corr_radius: 4
  scale_list: [0.125, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0]
  scale_corr_radius: 2
  n_downsample: 2
  context_norm: batch
  n_gru_layers: 3
  use_defom_context: true
  use_defom_feature: true
  depth_init: true
  scale_update: true
  drop_path_rate: 0.2
  # Depth Anything V2 weights, where the reference's scripts/download_dav2.sh puts them.
  dav2_checkpoint: checkpoints/depth_anything_v2_vits.pth
  precision: fp32
  winograd: auto  # 3x3 convolutions by Winograd F(4x4, 3x3) where faster; false: direct, as the reference
train:
  name: defomstereo_vits_sceneflow
  batch_size: 8
  lr: 2.0e-4
  wdecay: 1.0e-5
  num_steps: 200000
  image_size: [320, 736]
  train_iters: 18
  scale_iters: 8
  train_datasets: [sceneflow]   # cleanpass + finalpass of FlyingThings3D, Monkaa, Driving
  train_folds: [1]
  spatial_scale: [-0.2, 0.4]
  saturation_range: [0.0, 1.4]
  img_gamma: []
  do_flip: v                    # the reference's train_stereo.py default (--do_flip v)
  noyjitter: false
  clip_grad_norm: 1.0
  # BatchNorm trains, SyncBatchNorm over the ranks of a distributed run: the authors' runs
  # (torch.distributed.launch converts it and never calls freeze_bn()). `frozen` keeps the
  # running statistics (tiny fine-tuning batches); `until_validation` is the reference's
  # single-process behaviour (trains until the first validation at val_freq, frozen after).
  bn_mode: train
  seed: 1234
eval:
  valid_iters: 32
  scale_iters: 8
  datasets: [things]            # FlyingThings3D TEST finalpass, 400-image subset
