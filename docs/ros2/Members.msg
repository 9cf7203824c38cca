# encircle_msgs/Members: Who is on the field (a changing team): what an agent learns its membership from.
int64[<=4096] joining  # the vehicles not on the field at t = 0, by number
encircle_msgs/Change[<=4096] changes  # every loss and join that has taken effect so far, in time order
