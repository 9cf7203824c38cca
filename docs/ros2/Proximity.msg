# encircle_msgs/Proximity: The proximity sensor of the safety filter: what every vehicle senses, every tick.
float64[2] target_r  # true target position, m
float64[2] target_v  # true target velocity, m/s
encircle_msgs/Nearby[<=4096] vehicles  # the vehicles whose virtual points are within the sensing radius, by number
