# Fine-tuning DEFOM-Stereo ViT-S on your own data (a custom dataset, data.custom), from the
# ViT-S Scene Flow checkpoint, with the reference's KITTI fine-tuning recipe. What comes from where:
#  - everything not set here (model, AdamW weight decay, one-cycle schedule, 18 iterations with 8
#    scale updates, augmentation ranges, gradient clipping, frozen BatchNorm): sceneflow.yaml, the
#    reference's Scene Flow recipe (../shared/REFERENCE.md "Training recipe");
#  - batch 8, 50k steps, crop 352x1216: the reference's scripts/train_kitti.sh (as kitti.yaml);
#  - lr 2e-4: that script passes no --lr, so train_stereo.py's default applies; the paper's text
#    gives 1e-4 for fine-tuning. REFERENCE.md's rule is that the code wins, so 2e-4 here; try
#    train.lr=1e-4 for small sets;
#  - starting weights: the Scene Flow checkpoint (train.restore_ckpt), as the reference's
#    fine-tuning runs start from theirs (defomstereo_vits_sceneflow.pth, or your own
#    checkpoints/defomstereo_vits_sceneflow/defomstereo_vits_sceneflow.pth from sceneflow.yaml);
#  - the datasets: placeholders for yours (defom_synth --layout list writes this layout):
#    sparse 16-bit PNG ground truth as KITTI's; the crop must fit your images (the augmentor
#    scales them up when they are smaller, so a much smaller crop suits small images).
# Override from the command line, e.g.
#   defom_train --config configs/finetune_custom.yaml --set data.custom.myrig.list=my/train.txt
include: sceneflow.yaml
model:
  dav2_checkpoint: ""  # the DAv2 weights come with restore_ckpt
train:
  name: defomstereo_vits_custom
  restore_ckpt: checkpoints/defomstereo_vits_sceneflow.pth
  batch_size: 8
  lr: 2.0e-4
  num_steps: 50000
  image_size: [352, 1216]
  train_datasets: [custom:myrig]
  train_folds: [1]
  val_dataset: custom:myrig_val  # scored every val_freq steps (10k, the reference's default)
eval:
  datasets: [custom:myrig_val]
data:
  custom:
    myrig:
      list: datasets/myrig/train.txt  # "left right disparity [mask]" per line, relative to it
      disparity: png16                # value / 256, 0 = no ground truth (KITTI's encoding)
      sparse: true                    # sparse augmentor; loss and metrics on valid pixels only
    myrig_val:
      list: datasets/myrig/val.txt
      disparity: png16
      sparse: true
      # protocol: sparse defaults are KITTI's (valid gt > 0, Bad 3 pooled); change with
      # bad_threshold: 2 and max_disparity: 256 (valid gt < 256); the reported Bad-N columns
      # (default 0.5, 1, 2, 3, 4) with e.g. bad_thresholds: [1, 2, 3, 5]
