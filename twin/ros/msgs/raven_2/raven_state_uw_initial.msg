# raven_2/raven_state (msg/raven_state.msg) as published in uw-biorobotics/raven2 @6230dc5 (first commit).
# Fields and types in the published order (spacing normalised).
# The same fields, so a byte-identical layout, are in CSLDepend/raven2_sim @ac947a1 (2014-11)
# and @e183f16 (2015-02): this one file stands for all three.
Header hdr
int32 runlevel
int32 sublevel
int32 last_seq
int32[2] type
int32[6] pos
float32[18] ori
float32[18] ori_d
int32[6] pos_d
duration dt
int32[16] encVals
float32[16] tau
float32[16] mpos
float32[16] jpos
float32[16] mvel
float32[16] jvel
float32[16] mpos_d
float32[16] jpos_d
float32[2] grasp_d
float32[16] encoffsets
