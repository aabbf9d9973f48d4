# Deformed vertex positions of a mesh (float32, mm) in the robot base frame header.frame_id.
# Topology and rest pose come once in MeshTopology with the same mesh_id. header.stamp: acquisition time.
std_msgs/Header header
string mesh_id
uint32 vertex_count
float32[] positions_mm      # vertex_count*3, row-major
