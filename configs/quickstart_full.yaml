# The quickstart with the full DEFOM-Stereo ViT-S model (CCE, CFE, DI, SU), initialised from
# Depth Anything V2: needs checkpoints/depth_anything_v2_vits.pth. scripts/quickstart.sh --full.
include: quickstart.yaml
model:
  use_defom_context: true
  use_defom_feature: true
  depth_init: true
  scale_update: true
  dav2_checkpoint: checkpoints/depth_anything_v2_vits.pth
train:
  name: quickstart_full
  lr: 2.0e-4  # the Scene Flow recipe's: quickstart.yaml's 5e-4 is chosen for the baseline only
  scale_iters: 2
eval:
  scale_iters: 4
