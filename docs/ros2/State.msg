# encircle_msgs/State: agent i -> its out-neighbours, every tick (type "state").
encircle_msgs/Header header
float64[2] r_vv            # virtual-vehicle position (6), m
float64[2] r               # enclosing position R_i (16), m
float64[2] u               # input of the previous tick u_i^{k-1}, m/s
bool is_leader             # true: xc and meas are set
float64[2] xc              # consensus-filter state (34), m
float64[2] meas            # the leader's measurement this tick, m
