# Applied by lcmtypes/CMakeLists.txt to every C++ header lcm-gen writes (sed -E -f).
# LCM's generated _decodeNoHash resizes a vector to the message's count BEFORE checking that the
# buffer holds that many elements, and assigns a string of length (len - 1) for any len.  So a
# 60-byte message with a count of 2^30 makes a service zero-fill gigabytes (a multi-second stall,
# GBs of RSS), a negative count or string length throws std::length_error out of decode() (the
# handler dies: sync, planes, projection2d, nav exit), and INT32_MIN overflows (UBSan).
# Every element takes at least one byte, so a count larger than the bytes left is a lie:
# 1) before every `this->X.resize(this->N);`: refuse N < 0 or N > bytes left
s/^(\s*)this->([A-Za-z0-9_]+)(\[[a-z0-9]+\])?\.resize\(this->([A-Za-z0-9_]+)\);/\1if (this->\4 < 0 || this->\4 > maxlen - pos) return -1;\n&/
# 2) strings: the encoded length includes the NUL, so it is >= 1
s/^(\s*)if\((__[A-Za-z0-9_]+_len__) > maxlen - pos\) return -1;/\1if(\2 <= 0 || \2 > maxlen - pos) return -1;/
# 3) elements of string arrays: the same rule for their per-element length
s/^(\s*)if\(__elem_len > maxlen - pos\) return -1;/\1if(__elem_len <= 0 || __elem_len > maxlen - pos) return -1;/
