"""Data sets. Every loader (synthetic, kitti, cityscapes) returns the same sample dict:

| key | shape | meaning |
| `color/-1`, `color/0`, `color/1` | 3 x H x W float [0,1] | frames t-1, t, t+1 (network resolution) |
| `color_aug/-1`, `color_aug/0`, `color_aug/1` | 3 x H x W | same frames with colour augmentation (same jitter for all) |
| `K/0` .. `K/3` | 3 x 3 float | intrinsics in pixels at scale s (H/2^s x W/2^s) |
| `index` | int | sample index in the data set |
Optional ground truth (synthetic always, KITTI/Cityscapes for evaluation):
| `gt_depth` | 1 x H x W | metres, 0 = invalid |
| `gt_dynamic_mask` | 1 x H x W float 0/1 | moving-object pixels |
| `gt_flow` | 2 x H x W | pixels, flow of frame t to frame t-1 (where pixel u of t is found in t-1) |
| `gt_occlusion` | 1 x H x W float 0/1 | pixels of t not visible in t-1 |
| `gt_pose/-1`, `gt_pose/1` | 4 x 4 | T_cur_to_src: X_src = T @ X_cur |

Frame ids follow ManyDepth: the cost volume matches t against t-1; the losses use t-1 and t+1.
"""
FRAME_IDS = (0, -1, 1)
NUM_SCALES = 4
