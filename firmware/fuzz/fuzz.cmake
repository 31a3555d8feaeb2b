# The libFuzzer target of the codec (fuzz/fuzz_decode.c), for the posix board only:
#
#   CC=clang cmake -S firmware -B firmware/build/fuzz -DASN_FUZZ=ON
#   cmake --build firmware/build/fuzz --target fuzz_decode
#
# firmware/fuzz/run-fuzz does both, seeds a corpus from tests/data/protocol_vectors.json and runs
# it. The codec is compiled into the target itself, so that libFuzzer's coverage instrumentation
# and the sanitizers reach it (asn_core is built without them).
option(ASN_FUZZ "build the libFuzzer target fuzz_decode (needs clang)" OFF)

if(ASN_FUZZ)
  if(CMAKE_C_COMPILER_ID MATCHES "Clang")
    set(ASN_FUZZ_FLAGS -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all)
    add_executable(fuzz_decode fuzz/fuzz_decode.c core/asn_protocol.c)
    target_include_directories(fuzz_decode PRIVATE core)
    target_compile_options(fuzz_decode PRIVATE ${ASN_FUZZ_FLAGS} -g -O1 -fno-omit-frame-pointer)
    target_link_options(fuzz_decode PRIVATE ${ASN_FUZZ_FLAGS})
  else()
    message(WARNING "ASN_FUZZ needs clang (libFuzzer); ${CMAKE_C_COMPILER_ID} builds no fuzz_decode")
  endif()
endif()
