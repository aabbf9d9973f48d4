# Test type: nested messages and arrays of them.
std_msgs/Header header
Point point
Point[] points
Point[2] pair
Point[<=3] few
AllPrimitives prims
Empty empty
Empty[] empties
builtin_interfaces/Time[] times
Alignment[] alignments
uint8 tail
