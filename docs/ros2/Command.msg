# encircle_msgs/Command: Agent i -> world / robot base, every tick. (type "cmd")
encircle_msgs/Header header
float64 v  # linear speed command (10), m/s
float64 omega  # angular speed command (10), rad/s
float64[2] u  # virtual-vehicle input u_i^k, m/s
float64[2] r  # enclosing position R_i, m
float64[<=2] xc  # leaders: filter state, m
float64[<=2] meas  # leaders: the measurement used (held while the view of the target is down), m: what the world records
