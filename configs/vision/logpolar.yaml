# Vision pipeline of the thesis (Sec. 3.2.4): colour segmentation in a 150x150 log-polar image, binary
# morphology, biggest blob, centroid back-projected to image pixels (vmtorch.vision.segmentation), then stereo
# triangulation of the two centroids (vmtorch.vision.stereo).
segmentation:
  method: logpolar          # logpolar | full (the full-resolution Cartesian image)
  image_size: [320, 240]    # (W, H) of the camera images
  logpolar_size: [150, 150] # (radius bins, angle bins)
  center: null              # null: image centre (W/2, H/2) = principal point of the iCub simulator cameras
  max_radius: null          # null: half diagonal (200 px), the whole field of view
  open_kernel_px: 3         # elliptical opening (removes speckle), in log-polar pixels
  close_kernel_px: 3        # elliptical closing (fills holes)
  min_area_px: 4.0          # smallest blob accepted, Cartesian camera pixels
stereo:
  min_ray_angle_rad: 1.0e-3 # reject (nearly) parallel viewing rays
# HSV classes of the scene objects (OpenCV ranges: H 0..179, S and V 0..255; inclusive; a red hue wraps around 0).
# They must match the colours of configs/scene/*.yaml (tests/test_demo.py checks the rendered colours).
colors:
  target:                   # red wine glass (scene: H ~ 0, wraps around)
    hsv_ranges:
      - [[0, 120, 40], [8, 255, 255]]
      - [[172, 120, 40], [179, 255, 255]]
  obstacle:                 # green champagne glass (scene: H ~ 62)
    hsv_ranges:
      - [[48, 120, 40], [76, 255, 255]]
  ball:                     # blue babbling ball (scene: H ~ 116)
    hsv_ranges:
      - [[102, 120, 40], [130, 255, 255]]
