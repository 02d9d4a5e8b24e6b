# swarmform_policy(DIR CHIP EXPORT_TARGET HAS_FPU): the configure-time check both SDK ports run on
# a `swarmform export` folder.  Stops with a message naming the fix when its generated C
# (policy_contract.h, policy_model.h/.c) is
# missing, or when a chip without an FPU gets a float scheme (f32, w8a32: software float there,
# several times too slow for a tick); warns when the export's budget was checked for another
# target.  Sets SWARMFORM_SCHEME in the caller.  Plain CMake: tests/test_port_common.py runs it
# with `cmake -P`.
function(swarmform_policy dir chip export_target has_fpu)
  if(NOT EXISTS "${dir}/policy_contract.h" OR NOT EXISTS "${dir}/policy_model.h"
     OR NOT EXISTS "${dir}/policy_model.c")
    message(FATAL_ERROR "SWARMFORM_POLICY='${dir}' holds no policy_contract.h, policy_model.h/.c: make one with "
            "`swarmform export --model M.pt --quant int8 --target ${export_target} --out DIR`")
  endif()
  file(STRINGS "${dir}/policy_model.h" lines REGEX "^#define POLICY_(SCHEME_NAME|TARGET) ")
  string(REGEX MATCH "POLICY_SCHEME_NAME \"([a-z0-9]+)\"" _ "${lines}")
  set(scheme "${CMAKE_MATCH_1}")
  string(REGEX MATCH "POLICY_TARGET \"([a-z0-9]+)\"" _ "${lines}")
  set(target "${CMAKE_MATCH_1}")
  if(scheme STREQUAL "")
    message(FATAL_ERROR "${dir}/policy_model.h names no POLICY_SCHEME_NAME: export it again")
  endif()
  if(NOT has_fpu AND NOT scheme STREQUAL "int8")
    message(FATAL_ERROR "${dir} is a '${scheme}' export, but the ${chip} has no FPU: export with "
            "--quant int8 --target ${export_target}")
  endif()
  if(NOT target STREQUAL export_target)
    message(WARNING "${dir} was exported for '${target}': its flash and RAM budget was checked for "
            "that, not for ${export_target}")
  endif()
  message(STATUS "swarmform: ${scheme} policy from ${dir} on the ${chip}")
  set(SWARMFORM_SCHEME "${scheme}" PARENT_SCOPE)
endfunction()
