/* Prints the sizes, offsets and constants of comedilib.h that
 * maglev-drivers' src/comedi/ffi.rs mirrors, one "name value" a line.
 * Compiled and run by tests/comedi_layout.rs against Debian's libcomedi-dev. */
#include <comedilib.h>
#include <stddef.h>
#include <stdio.h>

#define S(t) printf("sizeof_" #t " %zu\n", sizeof(t))
#define A(t) printf("alignof_" #t " %zu\n", _Alignof(t))
#define O(t, f) printf("offsetof_" #t "_" #f " %zu\n", offsetof(t, f))
#define C(c) printf(#c " %lld\n", (long long)(c))

int main(void)
{
	S(lsampl_t); S(sampl_t);
	S(comedi_range); A(comedi_range); O(comedi_range, min); O(comedi_range, max); O(comedi_range, unit);
	S(comedi_insn); A(comedi_insn); O(comedi_insn, insn); O(comedi_insn, n); O(comedi_insn, data);
	O(comedi_insn, subdev); O(comedi_insn, chanspec); O(comedi_insn, unused);
	S(comedi_insnlist); O(comedi_insnlist, n_insns); O(comedi_insnlist, insns);
	S(comedi_cmd); A(comedi_cmd); O(comedi_cmd, subdev); O(comedi_cmd, flags); O(comedi_cmd, start_src);
	O(comedi_cmd, start_arg); O(comedi_cmd, scan_begin_src); O(comedi_cmd, scan_begin_arg);
	O(comedi_cmd, convert_src); O(comedi_cmd, convert_arg); O(comedi_cmd, scan_end_src);
	O(comedi_cmd, scan_end_arg); O(comedi_cmd, stop_src); O(comedi_cmd, stop_arg); O(comedi_cmd, chanlist);
	O(comedi_cmd, chanlist_len); O(comedi_cmd, data); O(comedi_cmd, data_len);
	S(comedi_polynomial_t); O(comedi_polynomial_t, coefficients); O(comedi_polynomial_t, expansion_origin);
	O(comedi_polynomial_t, order);
	C(COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS); C(COMEDI_OOR_NUMBER); C(COMEDI_OOR_NAN);
	C(COMEDI_TO_PHYSICAL); C(COMEDI_FROM_PHYSICAL);
	C(INSN_MASK_WRITE); C(INSN_MASK_READ); C(INSN_MASK_SPECIAL); C(INSN_READ); C(INSN_WRITE); C(INSN_BITS);
	C(INSN_CONFIG); C(INSN_GTOD);
	C(AREF_GROUND); C(AREF_COMMON); C(AREF_DIFF); C(AREF_OTHER);
	C(COMEDI_SUBD_UNUSED); C(COMEDI_SUBD_AI); C(COMEDI_SUBD_AO); C(COMEDI_SUBD_DI); C(COMEDI_SUBD_DO);
	C(COMEDI_SUBD_DIO); C(COMEDI_SUBD_COUNTER); C(COMEDI_SUBD_TIMER); C(COMEDI_SUBD_MEMORY);
	C(COMEDI_SUBD_CALIB); C(COMEDI_SUBD_PROC); C(COMEDI_SUBD_SERIAL); C(COMEDI_SUBD_PWM);
	C(COMEDI_INPUT); C(COMEDI_OUTPUT);
	C(SDF_BUSY); C(SDF_MAXDATA); C(SDF_RANGETYPE); C(SDF_CMD); C(SDF_SOFT_CALIBRATED); C(SDF_CMD_WRITE);
	C(SDF_CMD_READ); C(SDF_READABLE); C(SDF_WRITABLE); C(SDF_GROUND); C(SDF_COMMON); C(SDF_DIFF);
	C(SDF_OTHER); C(SDF_RUNNING); C(SDF_LSAMPL);
	C(TRIG_NONE); C(TRIG_NOW); C(TRIG_FOLLOW); C(TRIG_TIME); C(TRIG_TIMER); C(TRIG_COUNT); C(TRIG_EXT);
	C(TRIG_INT); C(CMDF_PRIORITY); C(CMDF_WAKE_EOS);
	C(UNIT_volt); C(UNIT_mA); C(UNIT_none);
	C(CR_PACK(5, 3, AREF_DIFF)); C(CR_PACK(0xffff, 0xff, AREF_OTHER)); C(CR_PACK(17, 0, AREF_GROUND));
	return 0;
}
