# The esp32 port: the board core + an exported policy as an ESP-IDF 5.x project (esp32, esp32c3).
#   . $IDF_PATH/export.sh
#   SWARMFORM_POLICY=<export dir> idf.py set-target esp32c3 build     (or -DSWARMFORM_POLICY=<dir>)
cmake_minimum_required(VERSION 3.16)
include($ENV{IDF_PATH}/tools/cmake/project.cmake)
project(swarmform_esp32)
