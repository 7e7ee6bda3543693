# cjik's compiled step kernel: a nanobind module on the Pinocchio C++ of the `pin` wheel the
# package depends on (its headers, shared libraries and CMake config under cmeel.prefix).
# Built by scikit-build-core from pyproject.toml; see cjik/solvers/kernel.py.
cmake_minimum_required(VERSION 3.18...3.31)
project(cjik_step LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 COMPONENTS Interpreter Development.Module NumPy REQUIRED)
# every cmeel.prefix on the interpreter's path (the build environment's pin, cmeel-eigen,
# cmeel-urdfdom-headers, cmeel-boost): Pinocchio's CMake config and what it finds
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
    "import os, sys; print(';'.join(sorted({os.path.join(p, 'cmeel.prefix') for p in sys.path if os.path.isdir(os.path.join(p, 'cmeel.prefix'))})))"
  OUTPUT_VARIABLE CMEEL_PREFIXES OUTPUT_STRIP_TRAILING_WHITESPACE)
list(PREPEND CMAKE_PREFIX_PATH ${CMEEL_PREFIXES})
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE)

find_package(nanobind CONFIG REQUIRED)
find_package(pinocchio CONFIG REQUIRED)
message(STATUS "cjik kernel: Pinocchio ${pinocchio_VERSION} from ${pinocchio_DIR}")

# what is compiled and how long it took, on the installer's terminal (cjik/_kernel/say.sh)
string(TIMESTAMP CJIK_BUILD_START "%s")
set(CJIK_SAY sh "${CMAKE_CURRENT_SOURCE_DIR}/say.sh")
execute_process(COMMAND ${CJIK_SAY}
  "cjik: compiling the step kernel (C++17 on Pinocchio ${pinocchio_VERSION}: step.cpp, cycle.cpp, model_text.cpp; about 3 minutes on 2 cores)")

# the model's loader once, for both modules (Boost.Serialization is most of the compile time)
add_library(cjik_model_text OBJECT model_text.cpp)
set_target_properties(cjik_model_text PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_link_libraries(cjik_model_text PRIVATE pinocchio::pinocchio_default)
# _step: the solvers' step (cjik/solvers/kernel.py); _cycle: the rest of Teleop's cycle
# (cjik/teleop/cycle.py)
nanobind_add_module(_step NOMINSIZE step.cpp $<TARGET_OBJECTS:cjik_model_text>)
nanobind_add_module(_cycle NOMINSIZE cycle.cpp $<TARGET_OBJECTS:cjik_model_text>)
add_custom_command(TARGET _step POST_BUILD
  COMMAND ${CJIK_SAY} "cjik: the step kernel compiled" "${CJIK_BUILD_START}" VERBATIM)
foreach(module _step _cycle)
  # the algorithms and serialisation only (not the parsers, collision or visualisers);
  # NumPy's C API for the arguments and records
  target_link_libraries(${module} PRIVATE pinocchio::pinocchio_default Python::NumPy)
  # (errno is never read: sqrt and friends need not set it; results are unchanged). No
  # -march: Eigen's alignment must match the pin wheel's libpinocchio (an AVX build of this
  # module lays out pinocchio::Data differently from the library and crashes).
  target_compile_options(${module} PRIVATE -fno-math-errno)
  target_compile_definitions(${module} PRIVATE CJIK_PINOCCHIO_BUILT="${pinocchio_VERSION}")
  # installed next to the cjik package in site-packages: the pin wheel's libraries are in
  # site-packages/cmeel.prefix/lib (importing pinocchio first loads them too)
  set_target_properties(${module} PROPERTIES INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib")
endforeach()
install(TARGETS _step _cycle LIBRARY DESTINATION cjik)
# the shipped robots and tasks inside the wheel (a source checkout reads them in place)
install(DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}/../../robots/" DESTINATION cjik/_data/robots)
install(DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}/../../tasks/" DESTINATION cjik/_data/tasks)
