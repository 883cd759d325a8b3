/*
 * cfkit GAP8 app: camera -> integer FCN on the 8-core cluster -> result to the STM32. The thin PMSIS platform
 * layer around core/cfk_net.c; everything it computes is specified and tested on the host (docs/deploy.md).
 *
 * Per frame, on the fabric controller (FC):
 *   1. wait for the HM01B0 capture (324 x 324, full frame) and queue the next one into the other buffer;
 *   2. crop 2 px on each side in place -> 320 x 320, the network's input;
 *   3. send one cluster task: every core runs cfk_infer_core with its id, a barrier after each band step;
 *   4. decode (argmax, LED probability, confidence) and send the 16-byte cfk_msg to the STM32, over CPX
 *      (function APP, GAP8 -> STM32; default) or raw on the UART (built with CFK_LINK=uart).
 * Clocks: FC 250 MHz, cluster 175 MHz at 1.2 V. Memory: everything static in L2 (no heap): two capture
 * buffers, the network blob (model_int8.h from `cfkit export`), the activation arena and the output maps.
 *
 * Not compiled or run by cfkit's tests: it needs the GAP SDK (see the Makefile and docs/deploy.md).
 */
#include <string.h>

#include "pmsis.h"

#include "bsp/bsp.h"
#include "bsp/camera/himax.h"

#ifndef CFK_LINK_UART
#include "cpx.h"
#endif

#include "cfk_msg.h"
#include "cfk_net.h"
#include "model_int8.h"

#ifndef NUM_CORES
#define NUM_CORES 8
#endif
#define CAM_SIDE 324u
#define CROP ((CAM_SIDE - CFK_MODEL_IN_WIDTH) / 2u)
#define CL_FREQ_HZ 175000000
#define FC_FREQ_HZ 250000000
#define REPORT_EVERY 64u

#if CFK_MODEL_IN_WIDTH > CAM_SIDE || CFK_MODEL_IN_HEIGHT > CAM_SIDE
#error "the network's input is larger than the camera frame"
#endif

static PI_L2 uint8_t frames[2][CAM_SIDE * CAM_SIDE];
static PI_L2 uint8_t arena[CFK_MODEL_ARENA_BYTES + 8u];
static PI_L2 int32_t maps[CFK_MODEL_OUT_CHANNELS * CFK_MODEL_OUT_HEIGHT * CFK_MODEL_OUT_WIDTH];
static PI_L2 cfk_model_t model;
static PI_L2 cfk_session_t session;

static struct pi_device camera;
static struct pi_device cluster;
static pi_task_t capture_task[2];
static const uint8_t *cluster_image;
static uint32_t cluster_cycles;

#ifdef CFK_LINK_UART
static struct pi_device uart;
#define LOG(...) printf(__VA_ARGS__)
#else
static CPXPacket_t txp;
#define LOG(...) cpxPrintToConsole(LOG_TO_CRTP, __VA_ARGS__)
#endif

static void barrier(void *arg)
{
    (void)arg;
    pi_cl_team_barrier();
}

static void infer_on_core(void *arg)
{
    (void)arg;
    cfk_infer_core(&session, cluster_image, maps, pi_core_id(), NUM_CORES, barrier, 0);
}

/* Runs on cluster core 0: fork the frame over all cores, count the cycles. */
static void cluster_entry(void *arg)
{
    pi_perf_conf(1 << PI_PERF_CYCLES);
    pi_perf_reset();
    pi_perf_start();
    pi_cl_team_fork(NUM_CORES, infer_on_core, arg);
    pi_perf_stop();
    cluster_cycles = pi_perf_read(PI_PERF_CYCLES);
}

/* 324 x 324 -> 320 x 320 in place: every destination row starts before its source row. */
static void crop_in_place(uint8_t *frame)
{
    uint32_t row;
    for (row = 0; row < CFK_MODEL_IN_HEIGHT; row++) {
        memmove(frame + row * CFK_MODEL_IN_WIDTH, frame + (row + CROP) * CAM_SIDE + CROP, CFK_MODEL_IN_WIDTH);
    }
}

static int open_camera(void)
{
    struct pi_himax_conf conf;
    pi_himax_conf_init(&conf);
    conf.format = PI_CAMERA_QVGA; /* overridden below: the FCN needs the full 324 x 324 array */
    pi_open_from_conf(&camera, &conf);
    if (pi_camera_open(&camera)) {
        return -1;
    }
    /* Full frame (324 x 324) as NanoCockpit configures it: QVGA window off (register 0x3010 = 0). */
    {
        uint8_t full = 0;
        pi_camera_reg_set(&camera, 0x3010, &full);
    }
    return 0;
}

static void send_result(const cfk_msg_t *msg)
{
    uint8_t wire[CFK_MSG_SIZE];
    cfk_msg_encode(msg, wire);
#ifdef CFK_LINK_UART
    pi_uart_write(&uart, wire, CFK_MSG_SIZE);
#else
    memcpy(txp.data, wire, CFK_MSG_SIZE);
    txp.dataLength = CFK_MSG_SIZE;
    cpxSendPacketBlocking(&txp);
#endif
}

static void halt(const char *what, int status)
{
    LOG("cfkit: %s failed: %s\n", what, cfk_status_text(status));
    for (;;) {
        pi_yield();
    }
}

static void run(void)
{
    struct pi_cluster_conf cl_conf;
    struct pi_cluster_task cl_task;
    cfk_result_t result;
    cfk_memory_t memory;
    cfk_msg_t msg;
    uint32_t frame_id = 0, cur = 0, start_us;
    int status;

#ifdef CFK_LINK_UART
    struct pi_uart_conf uart_conf;
    pi_uart_conf_init(&uart_conf);
    uart_conf.baudrate_bps = 115200;
    pi_open_from_conf(&uart, &uart_conf);
    if (pi_uart_open(&uart)) {
        pmsis_exit(-1);
    }
#else
    cpxInit();
    cpxEnableFunction(CPX_F_APP);
    cpxInitRoute(CPX_T_GAP8, CPX_T_STM32, CPX_F_APP, &txp.route);
#endif
    status = cfk_model_load(&model, cfk_model_blob, CFK_MODEL_BLOB_SIZE);
    if (status != CFK_OK) {
        halt("loading the network blob", status);
    }
    status = cfk_session_init(&session, &model, CFK_MODEL_BAND_ROWS, arena, sizeof arena);
    if (status != CFK_OK) {
        halt("preparing the row-band session", status);
    }
    cfk_memory_report(&session, &memory);
    LOG("cfkit: %s net, CRC %08lx, peak %lu B (arena %lu B)\n", CFK_MODEL_VARIANT, (unsigned long)model.crc32,
        (unsigned long)memory.total, (unsigned long)memory.arena);

    pi_cluster_conf_init(&cl_conf);
    pi_open_from_conf(&cluster, &cl_conf);
    if (pi_cluster_open(&cluster)) {
        halt("opening the cluster", CFK_ERR_ARG);
    }
    pi_freq_set(PI_FREQ_DOMAIN_CL, CL_FREQ_HZ);
    if (open_camera()) {
        halt("opening the camera", CFK_ERR_ARG);
    }

    pi_camera_control(&camera, PI_CAMERA_CMD_START, 0);
    pi_camera_capture_async(&camera, frames[cur], CAM_SIDE * CAM_SIDE, pi_task_block(&capture_task[cur]));
    start_us = pi_time_get_us();
    for (;;) {
        pi_task_wait_on(&capture_task[cur]);
        /* Keep the sensor busy: the next capture lands in the other buffer while the cluster works. */
        pi_camera_capture_async(&camera, frames[1u - cur], CAM_SIDE * CAM_SIDE,
                                pi_task_block(&capture_task[1u - cur]));
        crop_in_place(frames[cur]);
        cluster_image = frames[cur];
        pi_cluster_task(&cl_task, cluster_entry, 0);
        cl_task.stack_size = 2048;
        cl_task.slave_stack_size = 1024;
        pi_cluster_send_task_to_cl(&cluster, &cl_task);

        cfk_decode(&model, maps, &result);
        msg.frame_id = frame_id;
        msg.u_q4 = result.u_q4;
        msg.v_q4 = result.v_q4;
        msg.led_q16 = result.led_q16;
        msg.confidence_q16 = result.confidence_q16;
        send_result(&msg);
        frame_id++;
        if (frame_id % REPORT_EVERY == 0u) {
            uint32_t us = pi_time_get_us() - start_us;
            LOG("cfkit: %lu frames, %lu us/frame, cluster %lu cycles/frame\n", (unsigned long)frame_id,
                (unsigned long)(us / REPORT_EVERY), (unsigned long)cluster_cycles);
            start_us = pi_time_get_us();
        }
        cur = 1u - cur;
    }
}

int main(void)
{
    pi_bsp_init();
    pi_freq_set(PI_FREQ_DOMAIN_FC, FC_FREQ_HZ);
    __pi_pmu_voltage_set(PI_PMU_DOMAIN_FC, 1200);
    return pmsis_kickoff((void *)run);
}
