# liblsm: the native core.  Every kernel source is compiled twice, with LSM_DIM=2 and LSM_DIM=3,
# so 2D and 3D are compiled specialisations (no runtime dimension branch in an inner loop).
find_package(OpenMP REQUIRED COMPONENTS C)

set(LSM_DIM_SOURCES
  src/neighbours.c
  src/bonds.c
  src/contacts.c
  src/friction_local.c
  src/friction_schwarz.c
  src/friction_implicit.c
  src/integrate.c
  src/step.c)

# -O3, no FMA contraction (results must not depend on whether the compiler fuses a*b+c, and
# they match the NumPy reference more closely); -fno-math-errno only lets sqrt inline.
# No -march=native: the library must run on any x86-64 (CI machines differ).
set(LSM_C_FLAGS -O3 -ffp-contract=off -fno-math-errno -Wall -Wextra -Wno-unused-parameter)

foreach(d 2 3)
  add_library(lsm_d${d} OBJECT ${LSM_DIM_SOURCES})
  target_compile_definitions(lsm_d${d} PRIVATE LSM_DIM=${d})
  target_include_directories(lsm_d${d} PRIVATE include src)
  target_compile_options(lsm_d${d} PRIVATE ${LSM_C_FLAGS})
  set_target_properties(lsm_d${d} PROPERTIES C_STANDARD 11 C_STANDARD_REQUIRED ON POSITION_INDEPENDENT_CODE ON)
  target_link_libraries(lsm_d${d} PRIVATE OpenMP::OpenMP_C)
endforeach()

add_library(lsm SHARED src/api.c $<TARGET_OBJECTS:lsm_d2> $<TARGET_OBJECTS:lsm_d3>)
target_include_directories(lsm PRIVATE include src)
target_compile_options(lsm PRIVATE ${LSM_C_FLAGS})
set_target_properties(lsm PROPERTIES C_STANDARD 11 C_STANDARD_REQUIRED ON)
target_link_libraries(lsm PRIVATE OpenMP::OpenMP_C m)

install(TARGETS lsm LIBRARY DESTINATION lattice_solid/_native RUNTIME DESTINATION lattice_solid/_native)
