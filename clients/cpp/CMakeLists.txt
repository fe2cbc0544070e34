# C++ client of hagil.v1.GestureService, generated from the repository's proto at build time.
# Needs Debian's libgrpc++-dev, libprotobuf-dev and protobuf-compiler-grpc (scripts/install.sh --test-tools).
cmake_minimum_required(VERSION 3.18)
project(hagil_client_cpp LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(PkgConfig REQUIRED)
pkg_check_modules(GRPCPP REQUIRED IMPORTED_TARGET grpc++ protobuf)
find_program(PROTOC protoc REQUIRED)
find_program(GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)

set(PROTO_ROOT "${CMAKE_CURRENT_SOURCE_DIR}/../../protos" CACHE PATH "folder holding hagil/v1/*.proto")
set(PROTO_FILE "${PROTO_ROOT}/hagil/v1/gesture_service.proto")
set(GEN_DIR "${CMAKE_CURRENT_BINARY_DIR}/generated")
set(GEN_SRCS
  "${GEN_DIR}/hagil/v1/gesture_service.pb.cc"
  "${GEN_DIR}/hagil/v1/gesture_service.grpc.pb.cc")
file(MAKE_DIRECTORY "${GEN_DIR}")
add_custom_command(
  OUTPUT ${GEN_SRCS}
         "${GEN_DIR}/hagil/v1/gesture_service.pb.h"
         "${GEN_DIR}/hagil/v1/gesture_service.grpc.pb.h"
  COMMAND ${PROTOC}
          --proto_path=${PROTO_ROOT}
          --cpp_out=${GEN_DIR}
          --grpc_out=${GEN_DIR}
          --plugin=protoc-gen-grpc=${GRPC_CPP_PLUGIN}
          ${PROTO_FILE}
  DEPENDS ${PROTO_FILE}
  COMMENT "Generating C++ code from hagil/v1/gesture_service.proto")

add_library(hagil_client STATIC src/client.cc ${GEN_SRCS})
target_include_directories(hagil_client PUBLIC include "${GEN_DIR}")
target_link_libraries(hagil_client PUBLIC PkgConfig::GRPCPP)

add_executable(hagil_example examples/hagil_example.cc)
target_link_libraries(hagil_example PRIVATE hagil_client)
