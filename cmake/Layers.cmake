# The layers of the tree and the one direction of their dependencies (docs/ARCHITECTURE.md).
#
# Every library target names its layer with ngpmpc_layer(TARGET LAYER). A layer may use itself
# and the layers listed for it here, nothing else:
#   - at configure time, each library's link libraries are checked against this table;
#   - at build time (target `layer_check`, which every library depends on), each library's
#     sources and each public header are checked: an `#include "ngpmpc/<layer>/..."` (or a
#     generated `*.pb.h`, the proto layer) must name an allowed layer.
# Programs (apps, cli, bench, tests) sit above every layer and may use any library.
set(NGPMPC_LAYER_ALLOWS_common "")
set(NGPMPC_LAYER_ALLOWS_proto "")
set(NGPMPC_LAYER_ALLOWS_model "common")
set(NGPMPC_LAYER_ALLOWS_bus "common")
set(NGPMPC_LAYER_ALLOWS_bridge "bus;common")
set(NGPMPC_LAYER_ALLOWS_robot "model;bus;proto;common")
set(NGPMPC_LAYER_ALLOWS_recon "common")
set(NGPMPC_LAYER_ALLOWS_sim "robot;bridge;model;bus;common")
set(NGPMPC_LAYER_ALLOWS_server "recon;proto;common")
set(NGPMPC_LAYERS common proto model bus bridge robot recon sim server)

set_property(GLOBAL PROPERTY NGPMPC_LAYER_TARGETS "")

# ngpmpc_layer(target layer): `target` is a library of `layer`.
function(ngpmpc_layer target layer)
  if(NOT layer IN_LIST NGPMPC_LAYERS)
    message(FATAL_ERROR "ngpmpc_layer(${target}): unknown layer '${layer}' (${NGPMPC_LAYERS})")
  endif()
  set_property(TARGET ${target} PROPERTY NGPMPC_LAYER ${layer})
  set_property(GLOBAL APPEND PROPERTY NGPMPC_LAYER_TARGETS ${target})
endfunction()

# Called once at the end of the top-level CMakeLists: checks the link graph now and sets up the
# include check of every build.
function(ngpmpc_check_layers)
  get_property(targets GLOBAL PROPERTY NGPMPC_LAYER_TARGETS)
  set(manifest "")
  foreach(target ${targets})
    get_target_property(layer ${target} NGPMPC_LAYER)
    set(allowed ${layer} ${NGPMPC_LAYER_ALLOWS_${layer}})
    get_target_property(links ${target} LINK_LIBRARIES)
    if(links)
      foreach(dep ${links})
        if(TARGET ${dep})
          get_target_property(dep_layer ${dep} NGPMPC_LAYER)
          if(dep_layer AND NOT dep_layer IN_LIST allowed)
            message(FATAL_ERROR "layering: ${target} (layer ${layer}) links ${dep} (layer "
                                "${dep_layer}); ${layer} may use only: ${allowed}")
          endif()
        endif()
      endforeach()
    endif()
    get_target_property(sources ${target} SOURCES)
    get_target_property(dir ${target} SOURCE_DIR)
    foreach(src ${sources})
      if(NOT IS_ABSOLUTE ${src})
        set(src ${dir}/${src})
      endif()
      if(src MATCHES "\\.(cpp|h)$")
        string(APPEND manifest "${layer}|${src}\n")
      endif()
    endforeach()
    # Public headers: the layer is the folder under include/ngpmpc/.
    file(GLOB_RECURSE headers ${dir}/include/ngpmpc/*.h)
    foreach(h ${headers})
      string(REGEX REPLACE ".*/include/ngpmpc/([a-z_]+)/.*" "\\1" h_layer "${h}")
      string(APPEND manifest "${h_layer}|${h}\n")
    endforeach()
  endforeach()
  set(rules "")
  foreach(layer ${NGPMPC_LAYERS})
    string(REPLACE ";" "," allows "${NGPMPC_LAYER_ALLOWS_${layer}}")
    string(APPEND rules "${layer}=${allows}\n")
  endforeach()
  file(WRITE ${PROJECT_BINARY_DIR}/layers/manifest.txt "${manifest}")
  file(WRITE ${PROJECT_BINARY_DIR}/layers/rules.txt "${rules}")
  set(check_args -DMANIFEST=${PROJECT_BINARY_DIR}/layers/manifest.txt
                 -DRULES=${PROJECT_BINARY_DIR}/layers/rules.txt)
  add_custom_target(layer_check ALL
    COMMAND ${CMAKE_COMMAND} ${check_args} -P ${PROJECT_SOURCE_DIR}/cmake/check_layers.cmake
    COMMENT "layering: no include runs up a layer")
  foreach(target ${targets})
    add_dependencies(${target} layer_check)
  endforeach()
  if(NGPMPC_BUILD_TESTS)
    add_test(NAME Layers.NoUpwardInclude
             COMMAND ${CMAKE_COMMAND} ${check_args} -P ${PROJECT_SOURCE_DIR}/cmake/check_layers.cmake)
    # The check itself must fail on an upward include: a common-layer file that includes the
    # server layer, and a bus-layer file that includes a generated proto header.
    set(bad ${PROJECT_BINARY_DIR}/layers/upward_fixture)
    file(WRITE ${bad}/up.cpp "#include \"ngpmpc/common/dense_grid.h\"\n#include \"ngpmpc/server/service.h\"\n")
    file(WRITE ${bad}/pb.cpp "#include \"reconstruction.pb.h\"\n")
    file(WRITE ${bad}/manifest_up.txt "common|${bad}/up.cpp\n")
    file(WRITE ${bad}/manifest_pb.txt "bus|${bad}/pb.cpp\n")
    # Each must fail with the error that names the offending include, not for any reason.
    set(expect_up "layering error: [^\n]*/up.cpp: layer 'common' includes layer 'server'")
    set(expect_pb "layering error: [^\n]*/pb.cpp: layer 'bus' includes layer 'proto'")
    foreach(kind up pb)
      add_test(NAME Layers.CheckRejects_${kind}
               COMMAND ${CMAKE_COMMAND} -DMANIFEST=${bad}/manifest_${kind}.txt
                       -DRULES=${PROJECT_BINARY_DIR}/layers/rules.txt
                       -P ${PROJECT_SOURCE_DIR}/cmake/check_layers.cmake)
      set_tests_properties(Layers.CheckRejects_${kind} PROPERTIES LABELS unit
                           PASS_REGULAR_EXPRESSION "${expect_${kind}}")
    endforeach()
    set_tests_properties(Layers.NoUpwardInclude PROPERTIES LABELS unit)
  endif()
endfunction()
