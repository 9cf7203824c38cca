# encircle_msgs/Pose: a camera's pose of one vehicle, if poses are published apart
# from observations (e.g. by a motion-capture node).
encircle_msgs/Header header
float64 x                  # m
float64 y                  # m
float64 theta              # rad
