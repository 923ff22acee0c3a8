# Joint-reference FMU (FMI 2.0 co-simulation: hold, cubic move, hold), built by
# fmu/reference_fmu.py:build_reference_fmu() through the generic FMU builder
# (`smcspo fmu build --reference`).
cmake_minimum_required(VERSION 3.15)
project(smcspo_reference_fmu C)

set(FMI_MODEL_IDENTIFIER "" CACHE STRING "model identifier = library name")
set(FMI_HEADERS_DIR "" CACHE PATH "directory of fmi2Functions.h (fmpy's c-code)")
include(${CMAKE_CURRENT_SOURCE_DIR}/../fmu_common.cmake)
smcspo_fmu_require("smcspo fmu build --reference" FMI_MODEL_IDENTIFIER FMI_HEADERS_DIR)

add_library(${FMI_MODEL_IDENTIFIER} SHARED reference.c)
target_include_directories(${FMI_MODEL_IDENTIFIER} PRIVATE ${FMI_HEADERS_DIR})
# The same rounding as controller/trajectory.py: IEEE double, no FMA contraction.
target_compile_options(${FMI_MODEL_IDENTIFIER} PRIVATE -O2 -Wall -Wextra -ffp-contract=off -fno-fast-math)
smcspo_fmu_library(${FMI_MODEL_IDENTIFIER})
