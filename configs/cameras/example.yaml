# Intrinsics file for your own footage (scslam run --input FOLDER_OR_VIDEO --intrinsics THIS_FILE).
# Not a scslam config: give it with --intrinsics or data.intrinsics. Keys other than these are an error.
# These numbers are 7-Scenes' Kinect colour camera (640x480); the distortion is only an illustration.
fx: 585.0        # focal length in pixels along x (> 0), at the size below
fy: 585.0        # focal length in pixels along y (> 0)
cx: 320.0        # principal point x in pixels (OpenCV: the top-left pixel's centre is 0)
cy: 240.0        # principal point y in pixels
width: 640       # optional: the image size these numbers belong to; the frames are checked against it
height: 480      # optional: give both width and height or neither
fps: 30          # optional: frame rate, for the timestamps frame / fps of an image folder (default 10) and
                 # of a video whose container has none; data.timestamps (a file, one time in seconds per frame) overrides it
k1: -0.05        # optional OpenCV radial distortion coefficients (default 0); removed on read
k2: 0.01         # optional
p1: 0.0          # optional OpenCV tangential coefficients
p2: 0.0          # optional
k3: 0.0          # optional
# distortion: [-0.05, 0.01, 0.0, 0.0, 0.0]   # the same as one list in OpenCV order (4, 5, 8, 12 or 14
                                             # numbers), instead of k1 ... k3: give one form, not both
