# encircle_msgs/Clock: World -> everyone, every tick; ``done`` ends the run. (type "clock")
encircle_msgs/Header header
bool done  # the run is over
