# Test type: default values of every kind.
float64 x 0.5
int32 n -3
bool on true
string name "default name"
string bare plain
int32[] seq [1, 2, 3]
float32[3] fixed [1.5, 2.5, 3.5]
string[] names ["a", "b,c", 'd']
uint8[<=4] small [1, 2]
