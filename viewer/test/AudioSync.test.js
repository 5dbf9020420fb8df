// Unit tests of reading WAV samples for playback without decodeAudioData, and of keeping the
// sound with the face.
import assert from 'node:assert/strict';
import { test } from 'node:test';
import {
	AudioSync, DRIFT_DEADBAND_S, DRIFT_MAX_RATE, DRIFT_SEEK_S, driftCorrection, pcmWav,
} from '../src/AudioSync.js';

/** The part of an AudioContext that pcmWav uses: buffers of Float32 channels. */
const context = {
	createBuffer( channels, length, sampleRate ) {

		const data = Array.from( { length: channels }, () => new Float32Array( length ) );
		return {
			numberOfChannels: channels, length, sampleRate, data,
			copyToChannel( samples, c ) { data[ c ].set( samples ); },
		};

	},
};

/**
 * A WAV file of the given format with one extra chunk before the data (as many writers add).
 *
 * @param {number} code 1 PCM, 3 float
 * @param {number} bits
 * @param {number} channels
 * @param {number[]} values interleaved samples in -1..1
 */
function wav( code, bits, channels, values ) {

	const step = bits / 8;
	const data = values.length * step;
	const bytes = new ArrayBuffer( 12 + 24 + 10 + 8 + data );
	const view = new DataView( bytes );
	const ascii = ( at, text ) => [ ...text ].forEach( ( ch, i ) => view.setUint8( at + i, ch.charCodeAt( 0 ) ) );
	ascii( 0, 'RIFF' ); view.setUint32( 4, bytes.byteLength - 8, true ); ascii( 8, 'WAVE' );
	ascii( 12, 'fmt ' ); view.setUint32( 16, 16, true );
	view.setUint16( 20, code, true ); view.setUint16( 22, channels, true );
	view.setUint32( 24, 16000, true ); view.setUint32( 28, 16000 * step * channels, true );
	view.setUint16( 32, step * channels, true ); view.setUint16( 34, bits, true );
	ascii( 36, 'LIST' ); view.setUint32( 40, 2, true ); // an extra chunk before the data
	ascii( 46, 'data' ); view.setUint32( 50, data, true );
	values.forEach( ( v, i ) => {

		const at = 54 + i * step;
		if ( code === 3 ) view.setFloat32( at, v, true );
		else if ( bits === 16 ) view.setInt16( at, Math.round( v * 32767 ), true );
		else if ( bits === 24 ) {

			const n = Math.round( v * 8388607 );
			view.setUint16( at, n & 0xffff, true ); view.setInt8( at + 2, n >> 16 );

		} else if ( bits === 8 ) view.setUint8( at, Math.round( v * 127 + 128 ) );

	} );
	return bytes;

}

const VALUES = [ 0, 0.5, - 0.5, 0.25, - 1, 0.99 ];

for ( const [ code, bits, tolerance ] of [ [ 1, 8, 1 / 100 ], [ 1, 16, 1e-4 ], [ 1, 24, 1e-6 ], [ 3, 32, 1e-7 ] ] ) {

	test( `format ${ code }, ${ bits } bits: samples, channels and rate as written`, () => {

		const buffer = pcmWav( context, wav( code, bits, 2, VALUES ) );
		assert.equal( buffer.numberOfChannels, 2 );
		assert.equal( buffer.length, 3 );
		assert.equal( buffer.sampleRate, 16000 );
		VALUES.forEach( ( v, i ) => {

			const got = buffer.data[ i % 2 ][ Math.floor( i / 2 ) ];
			assert.ok( Math.abs( got - v ) <= tolerance, `sample ${ i }: ${ got } for ${ v }` );

		} );

	} );

}

test( 'anything else is left to decodeAudioData', () => {

	assert.equal( pcmWav( context, new TextEncoder().encode( 'ID3 an mp3 file....' ).buffer ), null );
	assert.equal( pcmWav( context, wav( 2, 4, 1, [] ) ), null ); // ADPCM
	assert.equal( pcmWav( context, new ArrayBuffer( 4 ) ), null );
	const truncated = wav( 1, 16, 1, VALUES ).slice( 0, 50 ); // no data chunk left
	assert.equal( pcmWav( context, truncated ), null );

} );

test( 'small drifts are left alone, larger ones slow or speed the sound, large ones restart it', () => {

	assert.deepEqual( driftCorrection( 0 ), { seek: false, rate: 1 } );
	assert.deepEqual( driftCorrection( DRIFT_DEADBAND_S / 2 ), { seek: false, rate: 1 } );
	const ahead = driftCorrection( 0.04 );
	const behind = driftCorrection( - 0.04 );
	assert.equal( ahead.seek, false );
	assert.ok( ahead.rate < 1 && ahead.rate >= 1 - DRIFT_MAX_RATE, `sound ahead plays slower: ${ ahead.rate }` );
	assert.ok( behind.rate > 1 && behind.rate <= 1 + DRIFT_MAX_RATE, `sound behind plays faster: ${ behind.rate }` );
	assert.deepEqual( driftCorrection( DRIFT_SEEK_S ), { seek: true, rate: 1 } );
	assert.deepEqual( driftCorrection( - 0.32 ), { seek: true, rate: 1 } );
	assert.deepEqual( driftCorrection( NaN ), { seek: false, rate: 1 } );

} );

/** The part of an AudioContext that AudioSync plays through, on a clock the test moves. */
function playingContext() {

	const sources = [];
	return {
		currentTime: 0,
		destination: {},
		sources,
		createBufferSource() {

			const source = {
				playbackRate: { value: 1 }, started: null, stopped: false,
				connect() {}, start( when, offset ) { this.started = offset; }, stop() { this.stopped = true; },
			};
			sources.push( source );
			return source;

		},
	};

}

test( 'a clip follows the face: rate nudged while close, restarted where the face is when far', () => {

	const context = playingContext();
	const sync = new AudioSync();
	sync.context = context;
	sync.enabled = true;
	sync.current = 'u1';
	sync.buffer = { duration: 3 };
	sync.startAt( 0.5 );
	context.currentTime = 1;
	assert.equal( sync.position(), 1.5 );

	// The face fell 50 ms behind: the sound slows, and its position counts the slower rate.
	sync.follow( 'u1', 1.45 );
	assert.ok( sync.rate < 1 );
	assert.equal( context.sources[ 0 ].playbackRate.value, sync.rate );
	context.currentTime = 2;
	assert.ok( Math.abs( sync.position() - ( 1.5 + sync.rate ) ) < 1e-12 );

	// The face's clock jumped 0.32 s back (its jitter buffer grew): restart the sound there.
	const face = sync.position() - 0.32;
	sync.follow( 'u1', face );
	assert.equal( sync.resyncs, 1 );
	assert.ok( context.sources[ 0 ].stopped );
	assert.equal( context.sources[ 1 ].started, face );
	assert.equal( sync.position(), face );
	assert.equal( sync.rate, 1 );

	// Another utterance shown, or the face not known: nothing changes.
	sync.follow( 'u2', 0 );
	sync.follow( 'u1', null );
	assert.equal( context.sources.length, 2 );

} );
