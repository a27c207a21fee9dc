# vgswarm detector after the paper (VG-Swarm, II.A and IV.A): a YOLO (v8-style C2f blocks, trained
# from scratch) with one more top-down / bottom-up path down to stride 4, and the stride-32 head
# replaced by a stride-4 (P2) head for tiny objects; channels cut to about 40 % of the small
# model. Heads: P2/4, P3/8, P4/16. The file name carries no Ultralytics scale letter on
# purpose, so that Ultralytics uses exactly these multiples instead of a packaged model.
nc: 3 # captor, target, obstacle
depth_multiple: 0.33
width_multiple: 0.25
max_channels: 1024

backbone:
  # [from, repeats, module, args]
  - [-1, 1, Conv, [64, 3, 2]] # 0-P1/2
  - [-1, 1, Conv, [128, 3, 2]] # 1-P2/4
  - [-1, 3, C2f, [128, True]] # 2
  - [-1, 1, Conv, [256, 3, 2]] # 3-P3/8
  - [-1, 6, C2f, [256, True]] # 4
  - [-1, 1, Conv, [512, 3, 2]] # 5-P4/16
  - [-1, 6, C2f, [512, True]] # 6
  - [-1, 1, Conv, [512, 3, 2]] # 7-P5/32 (context only, no head)
  - [-1, 3, C2f, [512, True]] # 8
  - [-1, 1, SPPF, [512, 5]] # 9

head:
  - [-1, 1, nn.Upsample, [None, 2, "nearest"]]
  - [[-1, 6], 1, Concat, [1]] # cat backbone P4
  - [-1, 3, C2f, [512]] # 12

  - [-1, 1, nn.Upsample, [None, 2, "nearest"]]
  - [[-1, 4], 1, Concat, [1]] # cat backbone P3
  - [-1, 3, C2f, [256]] # 15

  - [-1, 1, nn.Upsample, [None, 2, "nearest"]]
  - [[-1, 2], 1, Concat, [1]] # cat backbone P2
  - [-1, 3, C2f, [128]] # 18 (P2/4, tiny objects)

  - [-1, 1, Conv, [128, 3, 2]]
  - [[-1, 15], 1, Concat, [1]] # cat head P3
  - [-1, 3, C2f, [256]] # 21 (P3/8)

  - [-1, 1, Conv, [256, 3, 2]]
  - [[-1, 12], 1, Concat, [1]] # cat head P4
  - [-1, 3, C2f, [512]] # 24 (P4/16)

  - [[18, 21, 24], 1, Detect, [nc]] # Detect(P2, P3, P4)
