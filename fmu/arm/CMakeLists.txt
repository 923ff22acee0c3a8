# Robot-arm plant FMU (FMI 2.0 or 3.0 co-simulation), built by fmu/arm_build.py:
#   cmake -S fmu/arm -B build/... -DFMI_MODEL_IDENTIFIER=kuka_iiwa_arm
#         -DFMI_HEADERS_DIR=<fmpy>/c-code -DARM_GENERATED_DIR=<dir with arm_params.h> [-DARM_FMI_VERSION=3]
cmake_minimum_required(VERSION 3.15)
project(smcspo_arm_fmu C)

set(FMI_MODEL_IDENTIFIER "" CACHE STRING "model identifier = library name")
set(FMI_HEADERS_DIR "" CACHE PATH "directory of fmi2Functions.h (fmpy's c-code)")
set(ARM_GENERATED_DIR "" CACHE PATH "directory of the generated arm_params.h")
set(ARM_FMI_VERSION "2" CACHE STRING "FMI major version of the interface: 2 or 3")
option(ARM_FMI3_SCALARS "FMI 3.0: every element a scalar variable (q_1, ...) instead of arrays" OFF)
include(${CMAKE_CURRENT_SOURCE_DIR}/../fmu_common.cmake)
smcspo_fmu_require("smcspo fmu build" FMI_MODEL_IDENTIFIER FMI_HEADERS_DIR ARM_GENERATED_DIR)

# The FMU: FMI functions exported, nothing else needed at run time but libc/libm.
if(ARM_FMI_VERSION STREQUAL "3")
  set(ARM_FMI_SOURCE arm_fmi3.c)
elseif(ARM_FMI_VERSION STREQUAL "2")
  set(ARM_FMI_SOURCE arm_fmi2.c)
else()
  message(FATAL_ERROR "ARM_FMI_VERSION must be 2 or 3, got ${ARM_FMI_VERSION}")
endif()
add_library(${FMI_MODEL_IDENTIFIER} SHARED ${ARM_FMI_SOURCE} arm_core.c arm_dynamics.c)
# ../fmi3_common.inc, ../fmi3_unsupported.inc: shared with the controller FMU
target_include_directories(${FMI_MODEL_IDENTIFIER} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/..
                           ${ARM_GENERATED_DIR} ${FMI_HEADERS_DIR})
# fmi2Functions.h / fmi3Functions.h mark the FMI functions visibility("default") (FMI2_Export / FMI3_Export).
target_compile_options(${FMI_MODEL_IDENTIFIER} PRIVATE -Wall -Wextra -O3)
if(ARM_FMI3_SCALARS)
  target_compile_definitions(${FMI_MODEL_IDENTIFIER} PRIVATE ARM_FMI3_SCALARS=1)
endif()
smcspo_fmu_library(${FMI_MODEL_IDENTIFIER})

# The same dynamics as a plain library for tests (ctypes): arm_rnea, arm_mass_matrix, ...
add_library(${FMI_MODEL_IDENTIFIER}_dynamics SHARED arm_dynamics.c)
target_include_directories(${FMI_MODEL_IDENTIFIER}_dynamics PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${ARM_GENERATED_DIR})
target_compile_definitions(${FMI_MODEL_IDENTIFIER}_dynamics PRIVATE ARM_EXPORT_DYNAMICS)
target_compile_options(${FMI_MODEL_IDENTIFIER}_dynamics PRIVATE -Wall -Wextra -O3)
target_link_libraries(${FMI_MODEL_IDENTIFIER}_dynamics PRIVATE m)
set_target_properties(${FMI_MODEL_IDENTIFIER}_dynamics PROPERTIES PREFIX "")
