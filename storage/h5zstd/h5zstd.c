/* @file storage/h5zstd/h5zstd.c
 * @brief HDF5 filter plugin for zstd, registered filter 32015 (the id h5py, hdf5plugin,
 *        netCDF and the HDF Group's H5Zzstd use), so h5py, h5dump and ParaView read the
 *        brick store. C compilers only.
 *
 * Put the folder holding libh5zstd.so on HDF5_PLUGIN_PATH. The format is the HDF Group's:
 * each chunk is one zstd frame; cd_values[0] is the compression level (writers only; 3 when
 * absent, clamped to zstd's range). Decoding sizes its output from the frame header and
 * streams frames that do not record their size (zstd's streaming API writes those).
 *
 * Links libzstd only. libhdf5 comes from the host process, as hdf5plugin's plugins do: the
 * HDF5 symbols used to describe an error are weak, so they resolve where the host has libhdf5
 * in its global scope (h5dump, programs linked with it) and stay null where it was loaded
 * privately (h5py); HDF5 then reports only its own "filter returned failure". Buffers are
 * malloc/free, which is what HDF5 1.10's filter pipeline allocates and frees them with.
 */
#include <limits.h>
#include <stdint.h>
#include <stdlib.h>

#include <H5PLextern.h>
#include <zstd.h>

#define VX_H5ZSTD_FILTER_ID 32015
#define VX_H5ZSTD_DEFAULT_LEVEL 3
/* HDF5 chunks are smaller than 4 GiB; a frame claiming more is corrupt. */
#define VX_H5ZSTD_MAX_BYTES ((size_t)0xFFFFFFFFu)

extern __typeof__(H5Epush2) H5Epush2 __attribute__((weak));
extern __typeof__(H5E_ERR_CLS_g) H5E_ERR_CLS_g __attribute__((weak));
extern __typeof__(H5E_PLINE_g) H5E_PLINE_g __attribute__((weak));
extern __typeof__(H5E_CANTFILTER_g) H5E_CANTFILTER_g __attribute__((weak));

/* Pushes "h5zstd: <what>[: <detail>]" on HDF5's error stack when the host's HDF5 is visible. */
static void vx_h5zstd_error(const char *what, const char *detail)
{
    if (H5Epush2 == NULL || &H5E_ERR_CLS_g == NULL || &H5E_PLINE_g == NULL || &H5E_CANTFILTER_g == NULL) {
        return;
    }
    /* The filter already fails; a failure to record why has nowhere else to go. */
    (void)H5Epush2(H5E_DEFAULT, __FILE__, "h5zstd", __LINE__, H5E_ERR_CLS_g, H5E_PLINE_g, H5E_CANTFILTER_g,
                   "h5zstd: %s%s%s", what, detail ? ": " : "", detail ? detail : "");
}

/* Frames without a content size, or several frames: ZSTD_decompressStream into a growing
 * buffer. Returns the decoded size (0 on failure, *out freed). */
static size_t vx_h5zstd_decompress_stream(const void *in, size_t nbytes, void **out, size_t *out_size)
{
    ZSTD_DStream *stream = ZSTD_createDStream();
    ZSTD_inBuffer input = {in, nbytes, 0};
    size_t capacity = nbytes * 4 > ZSTD_DStreamOutSize() ? nbytes * 4 : ZSTD_DStreamOutSize();
    size_t produced = 0;
    size_t pending = 1; /* 0 once a frame is complete and flushed */
    unsigned char *buf = NULL;

    if (stream == NULL) {
        vx_h5zstd_error("cannot create a decompression stream", NULL);
        return 0;
    }
    if (capacity > VX_H5ZSTD_MAX_BYTES) {
        capacity = VX_H5ZSTD_MAX_BYTES;
    }
    buf = malloc(capacity);
    if (buf == NULL) {
        vx_h5zstd_error("out of memory", NULL);
        goto fail;
    }
    while (input.pos < input.size || pending != 0) {
        ZSTD_outBuffer output;
        if (produced == capacity) {
            unsigned char *grown;
            if (capacity >= VX_H5ZSTD_MAX_BYTES) {
                vx_h5zstd_error("frame decodes to more than 4 GiB", NULL);
                goto fail;
            }
            capacity = capacity > VX_H5ZSTD_MAX_BYTES / 2 ? VX_H5ZSTD_MAX_BYTES : capacity * 2;
            grown = realloc(buf, capacity);
            if (grown == NULL) {
                vx_h5zstd_error("out of memory", NULL);
                goto fail;
            }
            buf = grown;
        }
        output.dst = buf;
        output.size = capacity;
        output.pos = produced;
        pending = ZSTD_decompressStream(stream, &output, &input);
        if (ZSTD_isError(pending)) {
            vx_h5zstd_error("decompression failed", ZSTD_getErrorName(pending));
            goto fail;
        }
        produced = output.pos;
        if (input.pos == input.size && pending != 0 && output.pos < output.size) {
            vx_h5zstd_error("truncated frame", NULL);
            goto fail;
        }
    }
    ZSTD_freeDStream(stream);
    if (produced == 0) {
        free(buf);
        vx_h5zstd_error("frame decodes to nothing", NULL);
        return 0;
    }
    *out = buf;
    *out_size = capacity;
    return produced;

fail:
    free(buf);
    ZSTD_freeDStream(stream);
    return 0;
}

static size_t vx_h5zstd_decompress(const void *in, size_t nbytes, void **out, size_t *out_size)
{
    const unsigned long long content = ZSTD_getFrameContentSize(in, nbytes);
    void *buf;
    size_t n;

    if (content == ZSTD_CONTENTSIZE_ERROR) {
        vx_h5zstd_error("input is not a zstd frame", NULL);
        return 0;
    }
    if (content == ZSTD_CONTENTSIZE_UNKNOWN || ZSTD_findFrameCompressedSize(in, nbytes) != nbytes) {
        return vx_h5zstd_decompress_stream(in, nbytes, out, out_size);
    }
    if (content == 0 || content > VX_H5ZSTD_MAX_BYTES) {
        vx_h5zstd_error(content == 0 ? "frame decodes to nothing" : "frame claims more than 4 GiB", NULL);
        return 0;
    }
    buf = malloc((size_t)content);
    if (buf == NULL) {
        vx_h5zstd_error("out of memory", NULL);
        return 0;
    }
    n = ZSTD_decompress(buf, (size_t)content, in, nbytes);
    if (ZSTD_isError(n) || n != (size_t)content) {
        vx_h5zstd_error("decompression failed", ZSTD_isError(n) ? ZSTD_getErrorName(n) : "size differs from the frame header");
        free(buf);
        return 0;
    }
    *out = buf;
    *out_size = (size_t)content;
    return n;
}

static size_t vx_h5zstd_compress(const void *in, size_t nbytes, int level, void **out, size_t *out_size)
{
    const size_t bound = ZSTD_compressBound(nbytes);
    void *buf = malloc(bound);
    size_t n;

    if (buf == NULL) {
        vx_h5zstd_error("out of memory", NULL);
        return 0;
    }
    n = ZSTD_compress(buf, bound, in, nbytes, level);
    if (ZSTD_isError(n)) {
        vx_h5zstd_error("compression failed", ZSTD_getErrorName(n));
        free(buf);
        return 0;
    }
    *out = buf;
    *out_size = bound;
    return n;
}

/* H5Z_func_t: replaces *buf (nbytes valid) by the filtered bytes; returns their count, 0 on failure. */
static size_t vx_h5zstd_filter(unsigned int flags, size_t cd_nelmts, const unsigned int cd_values[], size_t nbytes,
                               size_t *buf_size, void **buf)
{
    void *out = NULL;
    size_t out_size = 0;
    size_t n;

    if (flags & H5Z_FLAG_REVERSE) {
        n = vx_h5zstd_decompress(*buf, nbytes, &out, &out_size);
    } else {
        /* Negative (fast) levels arrive as the unsigned two's complement HDF5 stores. */
        int level = cd_nelmts > 0 ? (int)cd_values[0] : VX_H5ZSTD_DEFAULT_LEVEL;
        if (level < ZSTD_minCLevel()) {
            level = ZSTD_minCLevel();
        } else if (level > ZSTD_maxCLevel()) {
            level = ZSTD_maxCLevel();
        }
        n = vx_h5zstd_compress(*buf, nbytes, level, &out, &out_size);
    }
    if (n == 0) {
        return 0;
    }
    free(*buf);
    *buf = out;
    *buf_size = out_size;
    return n;
}

static const H5Z_class2_t vx_h5zstd_class = {
    H5Z_CLASS_T_VERS,                  /* version of this struct */
    (H5Z_filter_t)VX_H5ZSTD_FILTER_ID, /* id */
    1,                                 /* encoder present */
    1,                                 /* decoder present */
    "zstd",                            /* name, stored in files' filter pipeline messages */
    NULL,                              /* can_apply: any type, any chunk */
    NULL,                              /* set_local: cd_values are the writer's */
    vx_h5zstd_filter,
};

H5PLUGIN_DLL H5PL_type_t H5PLget_plugin_type(void) { return H5PL_TYPE_FILTER; }

H5PLUGIN_DLL const void *H5PLget_plugin_info(void) { return &vx_h5zstd_class; }
