# What the CMakeLists.txt of every FMU of this project shares (fmu/arm, fmu/smcspo_controller,
# fmu/reference), included from each: include(${CMAKE_CURRENT_SOURCE_DIR}/../fmu_common.cmake).
# fmu/arm_build.py hashes this file with the FMU's own sources.

# C99, symbols hidden unless exported (fmi2Functions.h / fmi3Functions.h mark the FMI functions
# visibility("default")), position-independent code for the shared library.
set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_VISIBILITY_PRESET hidden)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

# smcspo_fmu_require(HOW VAR...): stop, naming the variable, when one of the -D settings the
# builder passes is empty; HOW is the command that builds the FMU.
macro(smcspo_fmu_require how)
  foreach(v ${ARGN})
    if(NOT ${v})
      message(FATAL_ERROR "${v} is not set (build with: ${how})")
    endif()
  endforeach()
endmacro()

# smcspo_fmu_library(TARGET): the FMU's binary needs nothing at run time but libc and libm
# (libgcc linked statically, no undefined symbols), and is named as its model identifier.
function(smcspo_fmu_library target)
  target_link_libraries(${target} PRIVATE m)
  target_link_options(${target} PRIVATE -static-libgcc -Wl,--no-undefined)
  set_target_properties(${target} PROPERTIES PREFIX "")
endfunction()
