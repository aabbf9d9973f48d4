# Spline through the markers, sampled at M arc lengths. Lengths and points in mm,
# frame header.frame_id (robot base). header.stamp: acquisition time of the source sample.
std_msgs/Header header
string parameterisation     # "arc_length", ...
uint8 dims                  # 2 or 3
float64 length_mm           # total arc length
float64[] knot_s_mm         # arc length at each marker (knot), K values
float64[] sample_s_mm       # arc length at each sample, M values
float64[] points_mm         # M*dims, row-major
float64[] tangents          # M*dims unit tangent vectors, row-major
