# Topology and rest pose of a mesh, latched: sent once (and repeated at the head of each recording).
# Rest positions in mm, float32, in the mesh frame header.frame_id.
std_msgs/Header header
string mesh_id
uint32 vertex_count
uint32[] triangle_indices   # T*3 vertex indices, counter-clockwise faces
float32[] rest_positions_mm # vertex_count*3, row-major
