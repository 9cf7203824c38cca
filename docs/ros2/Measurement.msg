# encircle_msgs/Measurement: a leader's target measurement, if published apart
# from observations (e.g. by an on-board detector).
encircle_msgs/Header header
float64[2] r               # measured target position (32), m
float64[2] v               # measured target velocity (Assumption 3), m/s
float64 theta              # target heading, rad
float64 omega              # target turn rate, rad/s
