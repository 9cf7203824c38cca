# encircle_msgs/State: Agent i -> its out-neighbours, every tick. (type "state")
encircle_msgs/Header header
float64[2] r_vv  # virtual-vehicle position (6), m
float64[2] r  # enclosing position R_i (16), m
float64[2] u  # input of the previous tick u_i^{k-1}, m/s
float64[<=2] xc  # leaders: consensus-filter state (34), m
float64[<=2] meas  # leaders: the measurement this tick, m
