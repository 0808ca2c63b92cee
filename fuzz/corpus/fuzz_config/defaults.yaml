# defom configuration, fully resolved (every key of every section)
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
  dav2_checkpoint: ""
  precision: fp32
train:
  name: defom-stereo
  batch_size: 8
  lr: 0.0002
  wdecay: 1.0e-05
  num_steps: 200000
  image_size: [320, 736]
  train_iters: 18
  scale_iters: 8
  train_datasets: [sceneflow]
  train_folds: [1]
  spatial_scale: [-0.2, 0.4]
  saturation_range: [0.0, 1.4]
  img_gamma: []
  do_flip: ""
  noyjitter: false
  clip_grad_norm: 1.0
  bn_mode: train
  channels_last: false
  seed: 1234
  num_workers: 2
  device: cpu
  restore_ckpt: ""
  restore_strict: true
  checkpoint_dir: checkpoints
  log_dir: runs
  val_freq: 10000
  save_latest_ckpt_freq: 1000
  save_ckpt_freq: 10000
  log_freq: 100
  dist_timeout_s: 1800
eval:
  valid_iters: 32
  scale_iters: 8
  datasets: [things]
  middlebury_res: H
data:
  datasets_root: datasets
  roots: {}
