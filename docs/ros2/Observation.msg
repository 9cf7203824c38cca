# encircle_msgs/Observation: world/camera -> agent i, every tick (type "obs").
encircle_msgs/Header header
float64[3] pose            # [x, y, theta] of vehicle i, m, m, rad
bool is_leader             # true: the fields below are set
float64[2] meas            # held noisy target measurement (32), m
float64[2] target_r        # target position (used only by an ideal, filterless sensor), m
float64[2] target_v        # measured target velocity (Assumption 3), m/s
float64 target_theta       # target heading, rad
float64 target_omega       # target turn rate, rad/s
