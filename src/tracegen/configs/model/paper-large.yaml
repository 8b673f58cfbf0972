# TraceGen model preset 'paper-large' (a copy of tracegen.model.config.PRESETS['paper-large']; tests keep them equal).
# Load with tracegen.model.load_config('model/paper-large.yaml', overrides=['decoder.num_layers=8']).
trace:
  grid_size: 20
  horizon: 32
  increment_scale:
  - 0.05
  - 0.05
  - 0.04
  increment_clip: 20.0
  retarget_interval: 0.05
  retarget_top_fraction: 0.02
rgb_primary:
  backend: hf
  source: facebook/dinov3-vitl16-pretrain-lvd1689m
  modality: rgb
  image_size: 384
  resize: bicubic
  mean:
  - 0.485
  - 0.456
  - 0.406
  std:
  - 0.229
  - 0.224
  - 0.225
  depth_max: 10.0
  depth_scale: 1.0
  depth_stem: false
  frozen: true
  output_norm: true
  conv_channels:
  - 32
  - 64
  - 128
  - 192
rgb_secondary:
  backend: hf
  source: google/siglip-base-patch16-384
  modality: rgb
  image_size: 384
  resize: bicubic
  mean:
  - 0.5
  - 0.5
  - 0.5
  std:
  - 0.5
  - 0.5
  - 0.5
  depth_max: 10.0
  depth_scale: 1.0
  depth_stem: false
  frozen: true
  output_norm: true
  conv_channels:
  - 32
  - 64
  - 128
  - 192
depth:
  backend: hf
  source: google/siglip-base-patch16-384
  modality: depth
  image_size: 384
  resize: bicubic
  mean:
  - 0.485
  - 0.456
  - 0.406
  std:
  - 0.229
  - 0.224
  - 0.225
  depth_max: 10.0
  depth_scale: 1.0
  depth_stem: true
  frozen: true
  output_norm: true
  conv_channels:
  - 32
  - 64
  - 128
  - 192
text:
  source: google-t5/t5-base
  tokenizer: ''
  max_length: 128
  frozen: true
  output_norm: true
fusion:
  width: 768
  keypoints: 0
  keypoint_frequencies: 4
  keypoint_source: tokens
  keypoint_grid: 32
  keypoint_channels: 32
decoder:
  num_layers: 12
  num_heads: 16
  head_dim: 64
  time_embed_dim: 512
  steps_per_frame: 2
  patch_size: 2
  timestep_scale: 1000.0
  mask_text_padding: true
  spatial_interpolation_scale: 1.875
  dropout: 0.0
  local_condition_dim: 64
flow:
  time_sampling: uniform
  logit_normal_mean: 0.0
  logit_normal_std: 1.0
  cond_drop_prob: 0.1
  text_drop_prob: 0.0
  mask_invisible: false
  target: displacement
  normalization: data
  moving_weight: 3.0
  moving_threshold: 0.02
  time_shift: 1.0
  hold_end: true
  prediction: sample
  min_sample_time: 0.05
  steps: 10
  solver: heun
  guidance_scale: 1.0
autocast_bf16: true
min_predicted_depth: 0.001
