# raven_2/raven_state (msg/raven_state.msg) as published in CSLDepend/raven2_sim @6499608 (2015-10-22).
# Fields and types in the published order (spacing normalised).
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
float32[16] mvel_d
float32[16] jvel
float32[16] mpos_d
float32[16] jpos_d
float32[2] grasp_d
float32[16] encoffsets
int32[16] current_cmd
