# encircle_msgs/Observation: World/camera -> agent i, every tick. (type "obs")
encircle_msgs/Header header
float64[3] pose  # [x, y, theta] of vehicle i, m, m, rad
float64[<=2] meas  # leaders: held noisy target measurement (32), m
encircle_msgs/Target[<=1] target  # leaders: the target as measured
float64[<=2] xc  # leaders: the filter state last commanded, m
encircle_msgs/Proximity[<=1] proximity  # safety filter on: the proximity sensor
encircle_msgs/Members[<=1] members  # a changing team: who is on the field
