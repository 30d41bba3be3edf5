# crtk_msgs/operating_state (before crtk_msgs 1.1.0), same fields
std_msgs/Header header
string state
bool is_homed
bool is_busy
