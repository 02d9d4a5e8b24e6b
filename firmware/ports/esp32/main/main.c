/*
 * esp32/main.c - the board core on an ESP32 or ESP32-C3 (ESP-IDF 5.x): the shared port loop over
 * UART0 or USB-Serial-JTAG (menuconfig), a millisecond clock from esp_timer, each ACTION to two
 * LEDC PWM outputs through core/mixer, and, with CONFIG_SWARMFORM_ESPNOW, neighbour messages by
 * ESP-NOW broadcast: the board's NEIGHBOUR_MSG, SHAPE and HANDSHAKE frames (the slot handshake's
 * chunks: the board claims its slot over ESP-NOW alone) go out whole (COBS + 0x00, at most 250
 * bytes) as one broadcast each, and frames heard are queued and handed to the board by the loop
 * (ports/common/frame_route.h does the routing and the queue).
 *
 * On the one shared channel (spec/channel.py, menuconfig's "radio channel preset"): the broadcast
 * goes out at that preset's PHY rate; each layer's NEIGHBOUR_MSG waits for the board's turn in the
 * team's round (ports/common/channel_turns.h: id x a frame's slot), sent from an esp_timer; the
 * layer timeout is the preset's window for the team's size; and the receive callback queues only
 * neighbour messages from the robots the last SENSE listed (the room's others would fill the queue).
 */
#include <string.h>

#include "board_config.h"
#include "driver/gpio.h"
#include "driver/ledc.h"
#include "esp_err.h"
#include "esp_idf_version.h"
#include "esp_timer.h"
#include "freertos/FreeRTOS.h"
#include "freertos/task.h"
#include "frame_route.h"
#include "drive.h"
#include "channel.h" /* the preset's PHY (spec/channel.py) */
#include "channel_turns.h"
#include "link_timing.h" /* UART0's baud, the receive buffer (spec/link_timing.py) */
#include "port_loop.h"
#include "sdkconfig.h"
#ifdef CONFIG_SWARMFORM_LINK_USB_JTAG
#include "driver/usb_serial_jtag.h"
#else
#include "driver/uart.h"
#endif
#if ESP_IDF_VERSION < ESP_IDF_VERSION_VAL(5, 1, 0)
#error "ESP-IDF 5.1 or later: the ESP-NOW receive callback takes esp_now_recv_info_t from 5.1"
#endif
#ifdef CONFIG_SWARMFORM_ESPNOW
#include "esp_event.h"
#include "esp_netif.h"
#include "esp_now.h"
#include "esp_wifi.h"
#include "nvs_flash.h"
#endif

static board_t board;
static proto_rx_t rx;
static route_out_t route;
static drive_t drive;
#ifdef CONFIG_SWARMFORM_ESPNOW
static route_rxq_t radio_q;
static portMUX_TYPE radio_mux = portMUX_INITIALIZER_UNLOCKED; /* the recv cb runs in the Wi-Fi task */
static const uint8_t BROADCAST[ESP_NOW_ETH_ALEN] = {0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF};
static uint32_t radio_send_failed;
static route_listen_t listen;  /* the last SENSE's ids: the Wi-Fi task reads it, the loop writes it */
static uint32_t listen_tick = 0xFFFFFFFFu;
/* a layer's frame waiting for its turn, sent by its timer */
typedef struct {
    uint8_t buf[PROTO_ESPNOW_MAX];
    size_t len;
    esp_timer_handle_t timer;
} held_t;
static held_t held[2];
static int64_t round0_us; /* when this tick's layer-0 frame was handed over: its round's start */
#endif

static uint32_t now_ms(void *ctx)
{
    (void)ctx;
    return (uint32_t)(esp_timer_get_time() / 1000);
}

static int serial_read_raw(uint8_t *buf, size_t cap, uint32_t wait_ms)
{
#ifdef CONFIG_SWARMFORM_LINK_USB_JTAG
    return usb_serial_jtag_read_bytes(buf, (uint32_t)cap, pdMS_TO_TICKS(wait_ms));
#else
    return uart_read_bytes(UART_NUM_0, buf, (uint32_t)cap, pdMS_TO_TICKS(wait_ms));
#endif
}

/* The first byte with a wait, then only what has already arrived: uart_read_bytes waits for all
 * `length` bytes, which would hold a short frame until the timeout. */
static int serial_read(uint8_t *buf, size_t cap, uint32_t wait_ms)
{
    int n, more;
    if (cap == 0) {
        return 0;
    }
    n = serial_read_raw(buf, 1, wait_ms);
    if (n <= 0 || cap == 1) {
        return n;
    }
    more = serial_read_raw(buf + 1, cap - 1, 0);
    return 1 + (more > 0 ? more : 0);
}

static void serial_write(void *ctx, const uint8_t *buf, size_t len)
{
    (void)ctx;
#ifdef CONFIG_SWARMFORM_LINK_USB_JTAG
    usb_serial_jtag_write_bytes(buf, len, portMAX_DELAY);
#else
    uart_write_bytes(UART_NUM_0, buf, len);
#endif
}

static int link_read(void *ctx, uint8_t *buf, size_t cap, uint32_t wait_ms)
{
    (void)ctx;
#ifdef CONFIG_SWARMFORM_ESPNOW
    { /* wait in 1 ms slices, so a radio frame never waits for a serial timeout */
        uint32_t waited = 0;
        for (;;) {
            int n = serial_read(buf, cap, 0);
            uint32_t queued;
            if (n != 0 || waited >= wait_ms) {
                return n < 0 ? 0 : n;
            }
            taskENTER_CRITICAL(&radio_mux);
            queued = radio_q.count;
            taskEXIT_CRITICAL(&radio_mux);
            if (queued > 0) {
                return 0;
            }
            vTaskDelay(1);
            waited += portTICK_PERIOD_MS;
        }
    }
#else
    {
        int n = serial_read(buf, cap, wait_ms);
        return n < 0 ? 0 : n; /* a serial link does not close */
    }
#endif
}

static void link_write(void *ctx, const uint8_t *buf, size_t len)
{
    (void)ctx;
    route_write(&route, buf, len);
#ifdef CONFIG_SWARMFORM_ESPNOW
    if (board.ticked && board.tick != listen_tick) { /* a SENSE ran: listen to the robots it listed */
        uint8_t ids[PROTO_SENSE_MAX_COUNT];
        int i;
        for (i = 0; i < board.n_nbr; ++i) {
            ids[i] = board.nbr[i].id;
        }
        taskENTER_CRITICAL(&radio_mux);
        route_listen_set(&listen, ids, board.n_nbr);
        taskEXIT_CRITICAL(&radio_mux);
        listen_tick = board.tick;
    }
#endif
}

#ifdef CONFIG_SWARMFORM_ESPNOW
static void send_now(const uint8_t *buf, size_t len)
{
    if (esp_now_send(BROADCAST, buf, len) != ESP_OK) {
        radio_send_failed++; /* the neighbours drop us from this layer at their deadline */
    }
}

static void held_due(void *arg) /* esp_timer task: the layer's turn has come */
{
    held_t *h = (held_t *)arg;
    send_now(h->buf, h->len);
}

/* A frame for the air: a neighbour message waits for the board's turn in its layer's round, the
 * rest (a SHAPE relay, a handshake chunk) goes now. */
static void radio_send(void *ctx, const uint8_t *buf, size_t len)
{
    const int layer = route_message_layer(buf, len);
    const unsigned n = board.episode.team_size, id = board.episode.id;
    const int64_t now = esp_timer_get_time();
    int64_t due;
    held_t *h;
    (void)ctx;
    if (layer < 0 || n == 0 || len > sizeof held[0].buf) {
        send_now(buf, len);
        return;
    }
    if (layer == 0) {
        uint32_t w0 = channel_window_us(0, n), w1 = channel_window_us(1, n);
        round0_us = now;
        board.layer_timeout_ms = ((w0 > w1 ? w0 : w1) + 999u) / 1000u; /* the preset's window for n */
        due = now + channel_hold_us(0, n, id);
    } else {
        due = round0_us + channel_layer1_round_us(n) + channel_hold_us(1, n, id);
    }
    h = &held[layer];
    esp_timer_stop(h->timer); /* a frame still held from the last tick is replaced */
    memcpy(h->buf, buf, len);
    h->len = len;
    if (due <= now) {
        send_now(h->buf, h->len);
    } else if (esp_timer_start_once(h->timer, (uint64_t)(due - now)) != ESP_OK) {
        send_now(h->buf, h->len);
    }
}

static void radio_recv(const esp_now_recv_info_t *info, const uint8_t *data, int len)
{
    int wanted;
    (void)info;
    if (len <= 0) {
        return;
    }
    taskENTER_CRITICAL(&radio_mux);
    wanted = route_radio_wanted(&listen, data, (size_t)len); /* a room's others are not queued */
    if (wanted) {
        route_rxq_push(&radio_q, data, (size_t)len); /* copies; full or oversize: dropped, counted */
    }
    taskEXIT_CRITICAL(&radio_mux);
}

static int radio_frame_in(void *ctx, uint8_t *buf, size_t cap)
{
    (void)ctx;
    for (;;) {
        size_t n;
        taskENTER_CRITICAL(&radio_mux);
        n = radio_q.count > 0 ? route_rxq_pop(&radio_q, buf, cap) : 0;
        taskEXIT_CRITICAL(&radio_mux);
        if (n == 0) {
            return 0;
        }
        if (route_radio_check(buf, n)) { /* only radio frames (route_radio_check) are taken from the air */
            return (int)n;
        }
    }
}

static void radio_init(void)
{
    wifi_init_config_t cfg = WIFI_INIT_CONFIG_DEFAULT();
    esp_now_peer_info_t peer;
    esp_err_t err = nvs_flash_init(); /* Wi-Fi keeps calibration data in NVS */
    if (err == ESP_ERR_NVS_NO_FREE_PAGES || err == ESP_ERR_NVS_NEW_VERSION_FOUND) {
        ESP_ERROR_CHECK(nvs_flash_erase());
        err = nvs_flash_init();
    }
    ESP_ERROR_CHECK(err);
    route_rxq_init(&radio_q);
    ESP_ERROR_CHECK(esp_netif_init());
    ESP_ERROR_CHECK(esp_event_loop_create_default());
    ESP_ERROR_CHECK(esp_wifi_init(&cfg));
    ESP_ERROR_CHECK(esp_wifi_set_storage(WIFI_STORAGE_RAM));
    ESP_ERROR_CHECK(esp_wifi_set_mode(WIFI_MODE_STA));
    ESP_ERROR_CHECK(esp_wifi_start());
    ESP_ERROR_CHECK(esp_wifi_set_channel(CONFIG_SWARMFORM_ESPNOW_CHANNEL, WIFI_SECOND_CHAN_NONE));
    ESP_ERROR_CHECK(esp_now_init());
    ESP_ERROR_CHECK(esp_now_register_recv_cb(radio_recv));
    memset(&peer, 0, sizeof peer);
    memcpy(peer.peer_addr, BROADCAST, ESP_NOW_ETH_ALEN);
    peer.channel = 0; /* the current channel */
    peer.ifidx = WIFI_IF_STA;
    peer.encrypt = false; /* broadcast frames cannot be encrypted */
    ESP_ERROR_CHECK(esp_now_add_peer(&peer));
    {
        esp_now_rate_config_t rate;
        esp_timer_create_args_t t;
        int layer;
        memset(&rate, 0, sizeof rate);
        rate.phymode = CHANNEL_PHY_MODE; /* the preset's PHY (ports/common/channel.h) */
        rate.rate = CHANNEL_PHY_RATE;
        ESP_ERROR_CHECK(esp_now_set_peer_rate_config(BROADCAST, &rate));
        memset(&t, 0, sizeof t);
        t.callback = held_due;
        t.name = "swarmform turn";
        for (layer = 0; layer < 2; ++layer) {
            t.arg = &held[layer];
            ESP_ERROR_CHECK(esp_timer_create(&t, &held[layer].timer));
        }
    }
}
#endif

static void serial_init(void)
{
#ifdef CONFIG_SWARMFORM_LINK_USB_JTAG
    usb_serial_jtag_driver_config_t cfg = USB_SERIAL_JTAG_DRIVER_CONFIG_DEFAULT();
    cfg.rx_buffer_size = LINK_RX_BUFFER_BYTES; /* a tick's input while the loop computes */
    ESP_ERROR_CHECK(usb_serial_jtag_driver_install(&cfg));
#else
    uart_config_t cfg;
    memset(&cfg, 0, sizeof cfg);
    cfg.baud_rate = LINK_UART0_BAUD; /* 921600: a layer of K_MAX messages in a quarter tick */
    cfg.data_bits = UART_DATA_8_BITS;
    cfg.parity = UART_PARITY_DISABLE;
    cfg.stop_bits = UART_STOP_BITS_1;
    cfg.flow_ctrl = UART_HW_FLOWCTRL_DISABLE;
    cfg.source_clk = UART_SCLK_DEFAULT;
    /* the driver's ISR empties the 128-byte FIFO into a buffer that holds a whole tick's input, so
     * neighbours' messages that arrive while the loop computes wait there */
    ESP_ERROR_CHECK(uart_driver_install(UART_NUM_0, LINK_RX_BUFFER_BYTES, 2 * PROTO_WIRE_MAX, 0, NULL, 0));
    ESP_ERROR_CHECK(uart_param_config(UART_NUM_0, &cfg));
#endif
}

static void set_wheel(ledc_channel_t ch, int dir_gpio, const drive_wheel_t *cmd)
{
    gpio_set_level((gpio_num_t)dir_gpio, (uint32_t)cmd->forward);
    ledc_set_duty(LEDC_LOW_SPEED_MODE, ch, (uint32_t)(cmd->duty * (float)PWM_MAX + 0.5f));
    ledc_update_duty(LEDC_LOW_SPEED_MODE, ch);
}

static void on_action(void *ctx, uint32_t tick, float u, float w)
{
    drive_wheel_t wheels[2];
    (void)ctx;
    (void)tick;
    drive_command(&drive, u, w, wheels);
    set_wheel(LEDC_CHANNEL_0, CONFIG_SWARMFORM_LEFT_DIR_GPIO, &wheels[0]);
    set_wheel(LEDC_CHANNEL_1, CONFIG_SWARMFORM_RIGHT_DIR_GPIO, &wheels[1]);
}

static void motor_init(void)
{
    const int pwm[2] = {CONFIG_SWARMFORM_LEFT_PWM_GPIO, CONFIG_SWARMFORM_RIGHT_PWM_GPIO};
    const int dir[2] = {CONFIG_SWARMFORM_LEFT_DIR_GPIO, CONFIG_SWARMFORM_RIGHT_DIR_GPIO};
    ledc_timer_config_t t;
    int i;
    memset(&t, 0, sizeof t);
    t.speed_mode = LEDC_LOW_SPEED_MODE; /* the only mode the esp32c3 has */
    t.duty_resolution = PWM_BITS;
    t.timer_num = LEDC_TIMER_0;
    t.freq_hz = PWM_FREQ_HZ;
    t.clk_cfg = LEDC_AUTO_CLK;
    ESP_ERROR_CHECK(ledc_timer_config(&t));
    for (i = 0; i < 2; ++i) {
        ledc_channel_config_t c;
        memset(&c, 0, sizeof c);
        c.gpio_num = pwm[i];
        c.speed_mode = LEDC_LOW_SPEED_MODE;
        c.channel = i == 0 ? LEDC_CHANNEL_0 : LEDC_CHANNEL_1;
        c.intr_type = LEDC_INTR_DISABLE;
        c.timer_sel = LEDC_TIMER_0;
        c.duty = 0;
        c.hpoint = 0;
        ESP_ERROR_CHECK(ledc_channel_config(&c));
        gpio_reset_pin((gpio_num_t)dir[i]);
        gpio_set_direction((gpio_num_t)dir[i], GPIO_MODE_OUTPUT);
        gpio_set_level((gpio_num_t)dir[i], 0);
    }
    ESP_ERROR_CHECK(drive_init(&drive, ROBOT_WHEEL_BASE, ROBOT_WHEEL_RADIUS, ROBOT_WHEEL_OMEGA_MAX,
                               LEFT_DIR_INVERT, RIGHT_DIR_INVERT) == MIXER_OK ? ESP_OK : ESP_ERR_INVALID_ARG);
}

static void loop_task(void *arg)
{
    port_io_t io;
    (void)arg;
    board_init(&board, CONFIG_SWARMFORM_BOARD_ID, CONFIG_SWARMFORM_LAYER_TIMEOUT_MS);
    proto_rx_init(&rx);
    route.serial = serial_write;
    route.action = on_action;
    route.ctx = NULL;
    io.read = link_read;
    io.write = link_write;
    io.now_ms = now_ms;
    io.ctx = NULL;
#ifdef CONFIG_SWARMFORM_ESPNOW
    route.radio = radio_send;
    io.frame_in = radio_frame_in;
#else
    route.radio = NULL; /* neighbour messages go over the host link */
    io.frame_in = NULL;
#endif
    port_loop(&board, &rx, &io); /* does not return: a serial link does not close */
    vTaskDelete(NULL);
}

void app_main(void)
{
    motor_init();
    serial_init();
#ifdef CONFIG_SWARMFORM_ESPNOW
    radio_init();
#endif
    xTaskCreate(loop_task, "swarmform", LOOP_STACK_BYTES, NULL, 5, NULL);
}
