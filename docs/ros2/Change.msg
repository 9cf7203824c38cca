# encircle_msgs/Change: A loss or a join that has taken effect, as the camera saw it.
float64 time  # when it happened (the event's time), s
int64 vehicle  # 1-based vehicle number
bool lose  # true: the vehicle is lost; false: it joined
