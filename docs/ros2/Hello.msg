# encircle_msgs/Hello: Agent i -> world and out-neighbours, during startup. (type "hello")
encircle_msgs/Header header
bool ready  # the agent hears all its in-neighbours
