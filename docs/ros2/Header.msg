# encircle_msgs/Header: the common header of schema version 1 (docs/runtime.md).
uint8 SCHEMA_VERSION=1
uint8 schema          # 1
string team           # must equal the team segment of the topic
uint32 src            # vehicle 1..N; 0 = the world / camera
uint64 boot           # sender incarnation, ns since epoch at start
uint64 seq            # strictly increasing per sender and topic within a boot
float64 stamp         # sender wall-clock time, s since epoch
int64 tick            # controller tick k (-1 for hello)
float64 t             # virtual time t_k, s
