# encircle_msgs/Target: What a leader's camera reports of the target besides its position.
float64[2] r  # target position (used only by an ideal sensor), m
float64[2] v  # measured target velocity (Assumption 3), m/s
float64 theta  # target heading, rad
float64 omega  # target turn rate, rad/s
