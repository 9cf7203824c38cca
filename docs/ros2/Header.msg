# encircle_msgs/Header: The common header of every message.
uint8 SCHEMA_VERSION=1
int64 schema  # schema version, 1
string team  # must equal the team segment of the key expression
int64 src  # vehicle 1..N; 0 = the world / camera
int64 boot  # sender incarnation, ns since epoch at start
int64 seq  # strictly increasing per sender and key
float64 stamp  # sender wall-clock time, s since epoch
int64 tick  # controller tick k (-1 for hello)
float64 t  # virtual time t_k, s
