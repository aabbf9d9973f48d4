# Test type: every primitive scalar, plus constants of several types.
bool B_TRUE=true
int8 I8_MIN=-128
uint64 U64_MAX=18446744073709551615
float64 PI=3.14159
string GREETING="hello world"
string BARE=unquoted text
byte BYTE_HEX=0x7f
bool flag
byte b
char c
int8 i8
uint8 u8
int16 i16
uint16 u16
int32 i32
uint32 u32
int64 i64
uint64 u64
float32 f32
float64 f64
string s
string<=8 bounded_s
