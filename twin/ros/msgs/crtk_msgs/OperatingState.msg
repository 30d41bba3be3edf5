# crtk_msgs/OperatingState (crtk_msgs >= 1.1.0); states DISABLED, ENABLED, PAUSED, FAULT
std_msgs/Header header
string state
bool is_homed
bool is_busy
