# HSV thresholds (OpenCV: H 0-179, S, V 0-255) for the marker colours in configs/rig/common.yaml,
# under the bench's lighting. `make markers-tune` shows masks and detections for one frame.
# hue [lo, hi] with lo > hi wraps through red: [170, 10] is 170-179 plus 0-10.
base: {hue: [170.0, 10.0], sat: [120.0, 255.0], val: [80.0, 255.0]}
mcp: {hue: [50.0, 70.0], sat: [120.0, 255.0], val: [80.0, 255.0]}
pip: {hue: [95.0, 115.0], sat: [120.0, 255.0], val: [80.0, 255.0]}
dip: {hue: [20.0, 35.0], sat: [120.0, 255.0], val: [80.0, 255.0]}
tip: {hue: [140.0, 160.0], sat: [120.0, 255.0], val: [80.0, 255.0]}
# Blob selection; pixel sizes at full resolution whatever decode_scale is.
min_area_px: 20.0
max_area_px: 5000.0
# Blob area over the area of the circle spanning its bounding box (a disc scores about 0.8-1).
min_circularity: 0.6
morph_kernel_px: 3
# After a good detection the next frame searches only this far around the last position.
roi_margin_px: 40
# +1: flexion bends a right-pointing finger towards image +y (down), palm down in the image.
flexion_sign: 1
# JPEG frames decode at 1/decode_scale resolution (1, 2, 4 or 8); 2 keeps the angle error target.
decode_scale: 2
# A runner-up blob scoring >= ambiguity_ratio x the best flags the marker ambiguous.
ambiguity_ratio: 0.5
# Angles beyond the hard stops (rig.finger.hard_stops_deg) by more than this are implausible.
angle_margin_deg: 5.0
# Chroma above the local background that a pixel needs to weigh in the sub-pixel centroid.
chroma_floor: 8.0
