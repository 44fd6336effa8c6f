/* Prints CR_PACK and CR_PACK_FLAGS of a grid of arguments, and CR_CHAN/CR_RANGE/CR_AREF of the
 * results, as computed by comedi.h's own macros. Output format, one vector a line:
 *   chan range aref flags packed packed_flags chan_of range_of aref_of
 * Used by scripts/gen-comedi-bindings.sh to write tests/data/cr_pack_vectors.txt. */
#include <comedi.h>
#include <stdio.h>

int main(void)
{
	static const unsigned chans[] = { 0, 1, 7, 15, 255, 256, 4095, 65535 };
	static const unsigned ranges[] = { 0, 1, 3, 15, 127, 255 };
	static const unsigned arefs[] = { AREF_GROUND, AREF_COMMON, AREF_DIFF, AREF_OTHER };
	static const unsigned flags[] = { 0, CR_ALT_FILTER, CR_ALT_SOURCE, CR_EDGE, CR_INVERT };
	for (unsigned c = 0; c < sizeof chans / sizeof *chans; c++)
		for (unsigned r = 0; r < sizeof ranges / sizeof *ranges; r++)
			for (unsigned a = 0; a < sizeof arefs / sizeof *arefs; a++)
				for (unsigned f = 0; f < sizeof flags / sizeof *flags; f++) {
					unsigned p = CR_PACK(chans[c], ranges[r], arefs[a]);
					unsigned pf = CR_PACK_FLAGS(chans[c], ranges[r], arefs[a], flags[f]);
					printf("%u %u %u %u %u %u %u %u %u\n", chans[c], ranges[r], arefs[a],
					       flags[f], p, pf, CR_CHAN(pf), CR_RANGE(pf), CR_AREF(pf));
				}
	return 0;
}
