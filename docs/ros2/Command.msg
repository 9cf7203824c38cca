# encircle_msgs/Command: agent i -> world / robot base, every tick (type "cmd").
encircle_msgs/Header header
float64 v                  # linear speed command (10), m/s
float64 omega              # angular speed command (10), rad/s
float64[2] u               # virtual-vehicle input u_i^k, m/s
float64[2] r               # enclosing position R_i, m
bool is_leader
float64[2] xc              # filter state (leaders), m
