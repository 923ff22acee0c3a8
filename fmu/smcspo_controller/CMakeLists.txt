# SMCSPO + extremum-seeking controller FMU (FMI 2.0 or 3.0 co-simulation), built by
# fmu/controller_fmu.py:build_controller_fmu() through fmu/arm_build.py
# (`smcspo fmu build --controller`):
#   cmake -S fmu/smcspo_controller -B build/... -DFMI_MODEL_IDENTIFIER=smcspo_controller
#         -DFMI_HEADERS_DIR=<fmpy>/c-code [-DSMCSPO_FMI_VERSION=3]
cmake_minimum_required(VERSION 3.15)
project(smcspo_controller_fmu C)

set(FMI_MODEL_IDENTIFIER "" CACHE STRING "model identifier = library name")
set(FMI_HEADERS_DIR "" CACHE PATH "directory of fmi2Functions.h (fmpy's c-code)")
set(SMCSPO_FMI_VERSION "2" CACHE STRING "FMI major version of the interface: 2 or 3")
option(SMCSPO_FMI3_SCALARS "FMI 3.0: every per-joint element a scalar variable (q_1, ...) instead of arrays" OFF)
include(${CMAKE_CURRENT_SOURCE_DIR}/../fmu_common.cmake)
smcspo_fmu_require("smcspo fmu build --controller" FMI_MODEL_IDENTIFIER FMI_HEADERS_DIR)

# FMI 3.0 is a thin layer over the FMI 2.0 wrapper, linked into the same library.
if(SMCSPO_FMI_VERSION STREQUAL "3")
  set(SMCSPO_FMI_SOURCES sources/fmi3_smcspo.c sources/fmi2_smcspo.c)
elseif(SMCSPO_FMI_VERSION STREQUAL "2")
  set(SMCSPO_FMI_SOURCES sources/fmi2_smcspo.c)
else()
  message(FATAL_ERROR "SMCSPO_FMI_VERSION must be 2 or 3, got ${SMCSPO_FMI_VERSION}")
endif()
add_library(${FMI_MODEL_IDENTIFIER} SHARED ${SMCSPO_FMI_SOURCES} sources/smcspo_core.c)
# ../fmi3_common.inc, ../fmi3_unsupported.inc: shared with the arm FMU
target_include_directories(${FMI_MODEL_IDENTIFIER} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/sources ${CMAKE_CURRENT_SOURCE_DIR}/..
                           ${FMI_HEADERS_DIR})
# Same rounding as the Python controller: IEEE double, no contraction into FMA,
# no fast-math (tests/test_controller_fmu*.py compare the two to 1e-9).
target_compile_options(${FMI_MODEL_IDENTIFIER} PRIVATE -O2 -Wall -Wextra -ffp-contract=off -fno-fast-math)
if(SMCSPO_FMI3_SCALARS)
  target_compile_definitions(${FMI_MODEL_IDENTIFIER} PRIVATE SMCSPO_FMI3_SCALARS=1)
endif()
smcspo_fmu_library(${FMI_MODEL_IDENTIFIER})
