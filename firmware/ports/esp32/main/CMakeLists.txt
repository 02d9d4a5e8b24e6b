# IDF 5.3 split `driver` into esp_driver_* components (5.x keeps `driver` as their umbrella; 6.x
# no longer does), so name the split ones where they exist.
if(IDF_VERSION_MAJOR GREATER 5 OR (IDF_VERSION_MAJOR EQUAL 5 AND IDF_VERSION_MINOR GREATER_EQUAL 3))
  set(drivers esp_driver_uart esp_driver_ledc esp_driver_gpio esp_driver_usb_serial_jtag)
else()
  set(drivers driver)
endif()
idf_component_register(SRCS "main.c" INCLUDE_DIRS "."
                       REQUIRES swarmform_core ${drivers} esp_timer esp_wifi esp_netif esp_event nvs_flash)
