# Test type: padding between fields of every size.
uint8 a
float64 b
uint8 c
uint16 d
uint8 e
uint32 f
uint8 g
int64 h
string s
float64 after_string
uint8[] bytes_then
float64[] f64s
uint8 odd
float64[2] fixed_after_odd
uint8 tail
