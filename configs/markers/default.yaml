# HSV thresholds (OpenCV: H 0-179, S, V 0-255) for the marker colours in configs/rig/common.yaml,
# under the bench's lighting. `make markers-tune` shows masks and detections for one frame.
base: {hue: [170.0, 179.0], sat: [120.0, 255.0], val: [80.0, 255.0]}
mcp: {hue: [50.0, 70.0], sat: [120.0, 255.0], val: [80.0, 255.0]}
pip: {hue: [95.0, 115.0], sat: [120.0, 255.0], val: [80.0, 255.0]}
dip: {hue: [20.0, 35.0], sat: [120.0, 255.0], val: [80.0, 255.0]}
tip: {hue: [140.0, 160.0], sat: [120.0, 255.0], val: [80.0, 255.0]}
min_area_px: 20.0
max_area_px: 5000.0
min_circularity: 0.6
morph_kernel_px: 3
roi_margin_px: 40
