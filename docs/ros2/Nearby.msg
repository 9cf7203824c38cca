# encircle_msgs/Nearby: A vehicle the camera sees within the receiver's sensing radius.
int64 vehicle  # 1-based vehicle number
float64[3] pose  # [x, y, theta] of that vehicle, m, m, rad
float64[2] velocity  # velocity of its virtual point, m/s
