# ArUco markers on the handheld device, as the kit models it (paper: DICT_6X6_100, 5-face cube
# of 58 mm with 48 mm markers, ids 0-4; jaw markers 6 and 7).
#
# Read by manipforce_lite.markers, which both textures the simulated device and (later) detects
# it, so printing, simulation and tracking agree on every id and size.
#
# Face frames: origin at the face centre; z = outward normal; x and y along the marker's
# right and up edges (OpenCV's corner order: top-left, top-right, bottom-right, bottom-left).
# `normal` and `up` name cube-frame axes. The -y face (toward the gripper) carries the mount
# and no marker: the gripper housing below would hide it from the tracker anyway.
schema_version: 1
dictionary: DICT_6X6_100

cube:
  frame: cube                        # in hardware/frames.yaml
  edge_m: 0.058
  marker_m: 0.048                    # black outer edge of the marker, border bit included
  faces:
    - {id: 0, normal: +y, up: +z}
    - {id: 1, normal: +x, up: +y}
    - {id: 2, normal: -x, up: +y}
    - {id: 3, normal: +z, up: +y}
    - {id: 4, normal: -z, up: +y}

jaws:
  # Larger than strictly needed on the hand: at 0.8 m a 1280 x 720 tracker resolves 28 mm
  # markers with about 3 pixels per cell, the least ArUco decodes reliably.
  marker_m: 0.028
  plate_m: 0.032                     # white plate the marker is printed on
  # Centre of the right jaw's marker with the jaws closed, in the ft frame (the left jaw's is
  # mirrored in x). Each marker moves with its fingertip pad, so the opening is the markers'
  # separation along x minus twice this x.
  center_closed_m: [0.016, 0.0134, 0.185]
  left:  {id: 6}                     # jaw on the -x side of the ft frame
  right: {id: 7}                     # jaw on the +x side

# ChArUco board for calibrating the tracker camera's intrinsics. Its own dictionary, so board
# markers are never mistaken for the device's.
charuco:
  dictionary: DICT_5X5_100
  squares_x: 7
  squares_y: 5
  square_m: 0.040
  marker_m: 0.030
